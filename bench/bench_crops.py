"""The face networks' input crops, OpenCV against the native operator (models/crops.py), on cold frames.

``python -m bench.bench_crops [--frames 150] [--rounds 3]``: the sample clips' frames at 640x480 as
``bench.bench_face`` reads them (150 frames, 138 MB: each is read from memory, not cache, once per method and
round), each frame's ROI from the detector (MediaPipe's, as the face stage's first frame). Per round, each method
runs on every frame in turn, the methods interleaved round by round: the mesh input (``crop_mediapipe`` + the 1/255
multiply vs ``crops.mesh_input``) and the detector input (``letterbox_mediapipe`` + ``to_input_tensor`` vs
``crops.detector_input``). Prints the median microseconds per frame of each and the ratio; run it pinned to one core
(``taskset -c 1``) and at each kernel level with ``HMVFAS_ISA``.

``--face-step``: instead, the whole default face step (``FaceStage.process``, tracking and per_frame mode) with the
OpenCV crops and with the native ones (the pipeline's ``native_mesh_crops`` / ``native_detector_input``), the two
interleaved round by round on the same stage.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence

import numpy as np


def _median_us(fn: Callable[[int], object], n: int) -> float:
    samples = []
    for i in range(n):
        t = time.perf_counter()
        fn(i)
        samples.append(time.perf_counter() - t)
    return 1e6 * statistics.median(samples)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_crops", description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150, help="cold frames per round (default 150)")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    parser.add_argument("--face-step", action="store_true", help="time the whole face step, OpenCV vs native crops")
    args = parser.parse_args(argv)
    if args.face_step:
        return _face_step(args.frames, args.rounds)

    from bench.bench_face import _frames
    from models import crops, native
    from models import detection as det
    from models import roi as roi_mod
    from models.attention import AttentionPipeline, TorchAttentionBackend
    from models.pipeline import TorchBackend

    status = native.ensure_loaded()
    if not status.available:
        raise SystemExit(f"bench crops: error: native kernels unavailable ({status.reason})")
    frames = _frames(args.frames)
    pipe = AttentionPipeline(TorchBackend("cpu"), TorchAttentionBackend("cpu"))
    rois = []
    for f in frames:
        found = pipe.detect(f)
        d = found[0] if found else None
        rois.append(roi_mod.roi_from_keypoints(d.box_xyxy, d.keypoints) if d else roi_mod.Roi(320, 240, 300, 0.1))
    mesh = np.empty((192, 192, 3), np.float32)
    lbox = np.empty((128, 128, 3), np.float32)
    methods: dict[str, Callable[[int], object]] = {
        "mesh cv2": lambda i: np.multiply(
            roi_mod.crop_mediapipe(frames[i], rois[i]), np.float32(1.0 / 255.0), out=mesh
        ),
        "mesh native": lambda i: crops.mesh_input(frames[i], rois[i], mesh),
        "detector cv2": lambda i: det.to_input_tensor(det.letterbox_mediapipe(frames[i])[0], -1.0, 1.0),
        "detector native": lambda i: crops.detector_input(frames[i], lbox),
    }
    print(f"kernels {native.active_isa()}; {len(frames)} cold 640x480 frames; median us per frame")
    for r in range(args.rounds):
        got = {name: _median_us(fn, len(frames)) for name, fn in methods.items()}
        print(
            f"round {r}: mesh cv2 {got['mesh cv2']:.0f} native {got['mesh native']:.0f} "
            f"({got['mesh cv2'] / got['mesh native']:.2f}x); detector cv2 {got['detector cv2']:.0f} "
            f"native {got['detector native']:.0f} ({got['detector cv2'] / got['detector native']:.2f}x)"
        )
    return 0


def _face_step(n_frames: int, rounds: int) -> int:
    from bench.bench_face import _frames
    from dms.face import FaceStage, FaceStageConfig
    from models import native
    from models.attention import AttentionPipeline
    from models.pipeline import TorchBackend

    status = native.ensure_loaded()
    if not status.available:
        raise SystemExit(f"bench crops: error: native kernels unavailable ({status.reason})")
    frames = _frames(n_frames)
    stage = FaceStage(FaceStageConfig(), backend=TorchBackend("cpu"))
    pipe = stage.pipeline
    if not isinstance(pipe, AttentionPipeline):
        raise SystemExit("bench crops: error: the default face stage is not the attention pipeline")
    native_flags = (pipe.native_mesh_crops, pipe.native_detector_input)
    print(f"kernels {native.active_isa()}; native crops here: mesh {native_flags[0]}, detector {native_flags[1]}")
    for r in range(rounds):
        got: dict[str, float] = {}
        for mode in ("tracking", "per_frame"):
            for name, flags in (("cv2", (False, False)), ("native", native_flags)):
                pipe.native_mesh_crops, pipe.native_detector_input = flags
                stage.reset()
                samples = []
                for f in frames:
                    t = time.perf_counter()
                    if mode == "per_frame":
                        stage.reset()
                    stage.process(f)
                    samples.append(time.perf_counter() - t)
                got[f"{mode} {name}"] = 1e3 * statistics.median(samples)
        print(
            f"round {r}: tracking cv2 {got['tracking cv2']:.3f} ms native {got['tracking native']:.3f} ms "
            f"({got['tracking cv2'] / got['tracking native']:.3f}x); per_frame cv2 {got['per_frame cv2']:.3f} ms "
            f"native {got['per_frame native']:.3f} ms ({got['per_frame cv2'] / got['per_frame native']:.3f}x)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
