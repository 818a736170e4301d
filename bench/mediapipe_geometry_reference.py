"""MediaPipe's own face geometry on given landmarks, for the side-by-side with dms/face_geometry.py.

Runs in the benchmark venv with mediapipe 0.10.21 (``bench/bench_face.py`` creates ``.cache/venv-bench-mediapipe``)
and imports nothing from this repository: FaceLandmarker's Python API needs a downloaded ``.task`` file, so this
runs MediaPipe's ``FaceGeometryPipelineCalculator`` (compiled into the wheel) in a small graph instead (one face
per packet, made a vector by ``ConcatenateNormalizedLandmarkListVectorCalculator``), with the
geometry metadata built from ``dms/face_geometry.json`` (the wheel does not ship it) and MediaPipe's environment
(top-left origin, vertical field of view 63 deg, near 1, far 10000).

    python bench/mediapipe_geometry_reference.py IN.npz OUT.npz

IN.npz: ``landmarks`` (N, 468, 3) normalised as MediaPipe's NormalizedLandmark (x / w, y / h, z / w), ``frame_wh``
(2,) int, ``data`` the JSON text; OUT.npz: ``transforms`` (N, 4, 4) float32, MediaPipe's pose transform matrices.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> int:
    import mediapipe as mp
    from mediapipe.framework.formats import landmark_pb2
    from mediapipe.tasks.cc.vision.face_geometry.proto import geometry_pipeline_metadata_pb2, mesh_3d_pb2

    src = np.load(argv[0])
    data = json.loads(str(src["data"]))
    meta = geometry_pipeline_metadata_pb2.GeometryPipelineMetadata()
    meta.input_source = geometry_pipeline_metadata_pb2.FACE_LANDMARK_PIPELINE
    for i, w in data["procrustes_landmark_basis"]:
        ref = meta.procrustes_landmark_basis.add()
        ref.landmark_id, ref.weight = int(i), float(w)
    mesh = meta.canonical_mesh
    mesh.vertex_type = mesh_3d_pb2.Mesh3d.VERTEX_PT
    mesh.primitive_type = mesh_3d_pb2.Mesh3d.TRIANGLE
    for x, y, z in data["canonical_vertices_cm"]:
        mesh.vertex_buffer.extend([x, y, z, 0.0, 0.0])
    mesh.index_buffer.extend([0, 1, 2])
    tmp = Path(tempfile.mkdtemp())
    meta_path = tmp / "geometry_pipeline_metadata_landmarks.binarypb"
    meta_path.write_bytes(meta.SerializeToString())
    graph = f"""
input_stream: "image"
input_stream: "landmarks"
output_stream: "geometry"
node {{ calculator: "ImagePropertiesCalculator" input_stream: "IMAGE:image" output_stream: "SIZE:size" }}
node {{ calculator: "ConcatenateNormalizedLandmarkListVectorCalculator" input_stream: "landmarks"
       output_stream: "multi_landmarks" }}
node {{
  calculator: "mediapipe.tasks.vision.face_geometry.FaceGeometryEnvGeneratorCalculator"
  output_side_packet: "ENVIRONMENT:env"
  options {{ [mediapipe.tasks.vision.face_geometry.FaceGeometryEnvGeneratorCalculatorOptions.ext] {{
    environment {{ origin_point_location: TOP_LEFT_CORNER
                  perspective_camera {{ vertical_fov_degrees: 63.0 near: 1.0 far: 10000.0 }} }} }} }}
}}
node {{
  calculator: "mediapipe.tasks.vision.face_geometry.FaceGeometryPipelineCalculator"
  input_side_packet: "ENVIRONMENT:env"
  input_stream: "IMAGE_SIZE:size"
  input_stream: "MULTI_FACE_LANDMARKS:multi_landmarks"
  output_stream: "MULTI_FACE_GEOMETRY:geometry"
  options {{ [mediapipe.tasks.vision.face_geometry.FaceGeometryPipelineCalculatorOptions.ext] {{
    metadata_file {{ file_name: "{meta_path}" }} }} }}
}}
"""
    out: list[np.ndarray] = []
    g = mp.CalculatorGraph(graph_config=graph)
    g.observe_output_stream(
        "geometry",
        lambda _s, p: out.extend(
            np.asarray(fg.pose_transform_matrix.packed_data, dtype=np.float32).reshape(4, 4, order="F")
            for fg in mp.packet_getter.get_proto_list(p)
        ),
    )
    g.start_run()
    w, h = (int(v) for v in src["frame_wh"])
    image = mp.Image(image_format=mp.ImageFormat.SRGB, data=np.zeros((h, w, 3), np.uint8))
    for t, face in enumerate(src["landmarks"]):
        lst = landmark_pb2.NormalizedLandmarkList()
        for x, y, z in face:
            lst.landmark.add(x=float(x), y=float(y), z=float(z))
        ts = mp.Timestamp(t + 1)
        g.add_packet_to_input_stream("image", mp.packet_creator.create_image(image).at(ts))
        g.add_packet_to_input_stream("landmarks", mp.packet_creator.create_proto(lst).at(ts))
    g.close()
    np.savez(argv[1], transforms=np.stack(out) if out else np.zeros((0, 4, 4), np.float32))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
