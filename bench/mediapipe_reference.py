"""Record MediaPipe's own outputs of the attention face mesh, for the equivalence tests (CI needs no mediapipe).

``python -m bench.mediapipe_reference`` (``--help``) runs MediaPipe 0.10.21 in its benchmark venv
(``.cache/venv-bench-mediapipe``, created by bench/bench_face.py's code on first use) on the shared test data and
writes ``tests/data/attention_mesh_reference.npz``:

- **net level**: our face pipeline makes the 192x192 input crop of one face per test frame (BlazeFace + the
  detection ROI, deterministic); MediaPipe's InferenceCalculator (its TFLite runtime with MediaPipe's custom
  operators) runs ``face_landmark_with_attention.tflite`` on exactly that crop, and all seven raw output tensors
  are stored, with a checksum of the crop (the test rebuilds the crop and checks it is the same input);
- **end to end**: ``mp.solutions.face_mesh.FaceMesh(static_image_mode=True, refine_landmarks=True,
  max_num_faces=20)`` on every test frame; the 478 landmarks of every face, x and y in frame pixels;
- **video mode** (tracking): ``FaceMesh(static_image_mode=False, max_num_faces=1, refine_landmarks=True)`` on
  every frame of ``VIDEO_CLIP`` (bundled, GRID, CC BY 4.0); the landmarks of every ``VIDEO_STRIDE``-th frame.

The frames are the shared images and clips (research-only clips are read, never copied; only landmark numbers
are stored) plus the bundled GRID sample clips.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
OUT = ROOT / "tests" / "data" / "attention_mesh_reference.npz"
CLIP_FRAMES = (0, 60)  # frame indices read from each clip
VIDEO_CLIP = ROOT / "sample_videos" / "bbaf2n.mpg"
VIDEO_STRIDE = 5
OUTPUT_NAMES = ("mesh", "lips", "right_eye", "left_eye", "right_iris", "left_iris", "presence_logit")

MP_WORKER = r"""
import os, sys
import numpy as np
import mediapipe as mp
from google.protobuf import text_format
from mediapipe.framework import calculator_pb2

data = np.load(sys.argv[1])
model = os.path.join(os.path.dirname(mp.__file__), "modules/face_landmark/face_landmark_with_attention.tflite")
# MediaPipe's tensor order: mesh, lips, left eye (image left), right eye, left iris, right iris, face flag
outs = ["mesh", "lips", "eye_image_left", "eye_image_right", "iris_image_left", "iris_image_right", "flag"]
g = 'input_stream: "image_in"\n' + "".join(f'output_stream: "f_{o}"\n' for o in outs)
g += '''node { calculator: "TfLiteCustomOpResolverCalculator" output_side_packet: "OP_RESOLVER:op_resolver" }
node { calculator: "ImageToTensorCalculator" input_stream: "IMAGE:image_in" output_stream: "TENSORS:tensors"
  options { [mediapipe.ImageToTensorCalculatorOptions.ext] { output_tensor_width: 192 output_tensor_height: 192
  output_tensor_float_range { min: 0.0 max: 1.0 } } } }
node { calculator: "InferenceCalculator" input_stream: "TENSORS:tensors" input_side_packet: "OP_RESOLVER:op_resolver"
  output_stream: "TENSORS:out"
  options { [mediapipe.InferenceCalculatorOptions.ext] { model_path: "%s" delegate { tflite {} } } } }
node { calculator: "SplitTensorVectorCalculator" input_stream: "out" %s
  options { [mediapipe.SplitVectorCalculatorOptions.ext] { %s } } }
''' % (model, " ".join(f'output_stream: "t_{o}"' for o in outs),
       " ".join(f"ranges: {{ begin: {i} end: {i + 1} }}" for i in range(len(outs))))
for o in outs:
    g += ('node { calculator: "TensorsToFloatsCalculator" '
          f'input_stream: "TENSORS:t_{o}" output_stream: "FLOATS:f_{o}" }}\n')
graph = mp.CalculatorGraph(graph_config=text_format.Parse(g, calculator_pb2.CalculatorGraphConfig()))
got = {o: [] for o in outs}
for o in outs:
    graph.observe_output_stream(
        f"f_{o}", lambda _n, p, o=o: got[o].append(np.array(mp.packet_getter.get_float_list(p))))
graph.start_run()
for k, crop in enumerate(data["crops"]):
    frame = mp.packet_creator.create_image_frame(image_format=mp.ImageFormat.SRGB, data=np.ascontiguousarray(crop))
    graph.add_packet_to_input_stream("image_in", frame.at(k))
graph.close()
result = {"net_" + o: np.stack(v).astype(np.float32) for o, v in got.items()}
mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=True, max_num_faces=20, refine_landmarks=True,
                                       min_detection_confidence=0.5)
points, counts = [], []
for key in sorted(k for k in data.files if k.startswith("frame_")):
    frame = data[key]
    h, w = frame.shape[:2]
    faces = mesh.process(np.ascontiguousarray(frame)).multi_face_landmarks or []
    counts.append(len(faces))
    for face in faces:
        points.append([(p.x * w, p.y * h) for p in face.landmark])
mesh.close()
import cv2
video = mp.solutions.face_mesh.FaceMesh(static_image_mode=False, max_num_faces=1, refine_landmarks=True)
cap = cv2.VideoCapture(sys.argv[3])
tracked = []
while True:
    ok, frame = cap.read()
    if not ok:
        break
    h, w = frame.shape[:2]
    faces = video.process(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)).multi_face_landmarks
    tracked.append([(p.x * w, p.y * h) for p in faces[0].landmark] if faces else [(np.nan, np.nan)] * 478)
video.close()
result["video_landmarks_px"] = np.array(tracked, dtype=np.float32)
result["e2e_landmarks_px"] = np.array(points, dtype=np.float32).reshape(-1, 478, 2)
result["e2e_faces"] = np.array(counts, dtype=np.int32)
result["mediapipe_version"] = np.array(mp.__version__)
np.savez(sys.argv[2], **result)
"""


def test_frames() -> list[tuple[str, np.ndarray]]:
    """(name, BGR frame) of every reference frame, in a fixed order: the shared images, then CLIP_FRAMES of every
    shared and sample clip. Frames of different sizes stay separate arrays."""
    import cv2

    frames: list[tuple[str, np.ndarray]] = []
    images = [DATA / "images" / "astronaut.png"] + sorted((DATA / "images" / "dlib_faces_train").glob("*.jpg"))
    for p in images:
        img = cv2.imread(str(p))
        if img is None:
            raise SystemExit(f"cannot read {p}")
        frames.append((p.name, img))
    clips = sorted(p for p in (DATA / "videos").iterdir() if p.suffix in (".avi", ".mpg", ".mp4"))
    shared = {p.name for p in clips}
    clips += sorted(p for p in (ROOT / "sample_videos").glob("*.mp*") if p.name not in shared)
    for clip in clips:
        cap = cv2.VideoCapture(str(clip))
        k = 0
        while k <= max(CLIP_FRAMES):
            ok, f = cap.read()
            if not ok:
                break
            if k in CLIP_FRAMES:
                frames.append((f"{clip.name}#{k}", f))
            k += 1
        cap.release()
    return frames


def reference_crops(frames: list[tuple[str, np.ndarray]]) -> list[tuple[int, np.ndarray]]:
    """(frame index, 192x192 RGB crop) of the best-scoring detection of each frame with a face: BlazeFace and the
    detection ROI of our pipeline (torch operators, one thread)."""
    import torch

    from models import roi as roi_mod
    from models.pipeline import FacePipeline, TorchBackend

    torch.set_num_threads(1)
    pipe = FacePipeline(TorchBackend("cpu", native=False))
    crops = []
    for k, (_name, frame) in enumerate(frames):
        detections = pipe.detect(frame)
        if detections:
            d = detections[0]
            crops.append((k, roi_mod.crop(frame, roi_mod.roi_from_keypoints(d.box_xyxy, d.keypoints))))
    return crops


def crop_checksum(crop: np.ndarray) -> int:
    """A position-weighted checksum of a uint8 crop (equal crops, equal checksums)."""
    flat = crop.reshape(-1).astype(np.int64)
    return int((flat * (np.arange(flat.size, dtype=np.int64) % 251 + 1)).sum())


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.mediapipe_reference", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=OUT, help=f"output .npz (default {OUT.relative_to(ROOT)})")
    parser.add_argument("--no-install", action="store_true", help="do not create the MediaPipe venv")
    args = parser.parse_args(list(argv) if argv is not None else None)
    from bench.bench_face import ensure_mediapipe_venv

    mp_python = ensure_mediapipe_venv(not args.no_install)
    if mp_python is None:
        print("python -m bench.mediapipe_reference: error: no MediaPipe venv", file=sys.stderr)
        return 2
    if not DATA.is_dir():
        print(f"python -m bench.mediapipe_reference: error: no test data at {DATA}", file=sys.stderr)
        return 2
    import cv2

    frames = test_frames()
    crops = reference_crops(frames)
    with tempfile.TemporaryDirectory() as tmp:
        inputs = Path(tmp) / "in.npz"
        outputs = Path(tmp) / "out.npz"
        rgb = {f"frame_{k:04d}": cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for k, (_n, f) in enumerate(frames)}
        np.savez(inputs, crops=np.stack([c for _, c in crops]), **rgb)
        proc = subprocess.run(
            [str(mp_python), "-c", MP_WORKER, str(inputs), str(outputs), str(VIDEO_CLIP)],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["worker failed"])[-1]
            print(f"python -m bench.mediapipe_reference: error: MediaPipe worker: {last}", file=sys.stderr)
            return 1
        got = dict(np.load(outputs))
    mp_order = ("mesh", "lips", "eye_image_left", "eye_image_right", "iris_image_left", "iris_image_right", "flag")
    record: dict[str, Any] = {
        f"net_{ours}": got[f"net_{theirs}"] for ours, theirs in zip(OUTPUT_NAMES, mp_order, strict=True)
    }
    record["net_frame_index"] = np.array([k for k, _ in crops], dtype=np.int32)
    record["net_crop_checksum"] = np.array([crop_checksum(c) for _, c in crops], dtype=np.int64)
    record["e2e_landmarks_px"] = got["e2e_landmarks_px"]
    record["e2e_faces"] = got["e2e_faces"]
    record["frame_names"] = np.array([n for n, _ in frames])
    video = got["video_landmarks_px"]
    record["video_frame_index"] = np.arange(0, len(video), VIDEO_STRIDE, dtype=np.int32)
    record["video_landmarks_px"] = video[::VIDEO_STRIDE]
    record["mediapipe_version"] = got["mediapipe_version"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **record)
    summary = {
        "frames": len(frames),
        "crops": len(crops),
        "faces": int(record["e2e_faces"].sum()),
        "out": str(args.out),
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
