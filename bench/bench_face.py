"""Face-stage speed: our face stage against MediaPipe 0.10.21 face_mesh (refine_landmarks=True), same frames.

``python -m bench face`` (or ``python -m bench.bench_face --help``). On the same 640x480 frames (the sample
clips, resized), on 1 core and on 2 cores (CPU affinity of a worker process; torch with as many threads as
cores and, on 2 cores, also with 1 thread), it reports ms per frame for the detector, the landmark model and
the whole detect-or-track step, MediaPipe's ms per frame for ``FaceMesh(static_image_mode=False).process``
(its tracking step) and ``static_image_mode=True`` (detector on every frame), the fps ratio ours / MediaPipe's
(tracking variants against MediaPipe's tracking step, the goal >= 1.0x; per_frame variants also against its
static step) and where our time goes. Our variants (only the default with ``--no-alternatives``; the default
and the forced paths only with ``--paths-only``): the default face stage (attention mesh, tracking, each network
on the path measured fastest on this machine, ``face.native_kernels = "auto"``; the report names what it chose),
the same stage forced on every path at every instruction-set level this CPU runs (``path_variants``: the mesh as
one native operator and the eager modules with native blocks, each at x86-64-v4 / v3 / baseline in a worker with
``HMVFAS_ISA`` set, then torch's operators only), the attention mesh in per_frame mode (the detector on every
frame, as ``[pipeline] face_mode = "per_frame"``), FaceMesh + the iris model in both modes, and FaceMesh + iris
with the nets on LiteRT (XNNPACK, MediaPipe's CPU runtime; models/litert.py) - separating what the runtime
costs from what the models cost. Both sides refine the eyes unless ``--no-refine-eyes`` is given (then
FaceMesh alone against face_mesh without refinement). MediaPipe runs
in a benchmark-only virtual environment (``.cache/venv-bench-mediapipe``, created on first run with
``python -m venv`` + ``pip install mediapipe==0.10.21``; it pulls numpy 1.26) as a subprocess; timings come
back as JSON. Results are also written to ``bench/results/face.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

from control.infra.atomic import atomic_write

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
MP_VERSION = "0.10.21"
MP_VENV = ROOT / ".cache" / "venv-bench-mediapipe"
RESULTS = ROOT / "bench" / "results" / "face.json"
FRAME_WH = (640, 480)
WARMUP = 15

MP_WORKER = r"""
import json, os, sys, time
import numpy as np
import cv2
cores = int(sys.argv[2])
refine = len(sys.argv) > 3 and sys.argv[3] == "1"
static = len(sys.argv) > 4 and sys.argv[4] == "static"
os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:cores]))
import mediapipe as mp
frames = np.load(sys.argv[1])
rgb = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in frames]  # not timed: MediaPipe wants RGB
mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=static, max_num_faces=1, refine_landmarks=refine,
                                       min_detection_confidence=0.5, min_tracking_confidence=0.5)
for f in rgb[:15]:
    mesh.process(f)
mesh.close()
mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=static, max_num_faces=1, refine_landmarks=refine,
                                       min_detection_confidence=0.5, min_tracking_confidence=0.5)
times, found = [], 0
for f in rgb:
    t = time.perf_counter()
    r = mesh.process(f)
    times.append(time.perf_counter() - t)
    found += r.multi_face_landmarks is not None
mesh.close()
print(json.dumps({"step_s": times, "found": found, "frames": len(rgb), "version": mp.__version__,
                  "refine_landmarks": refine, "static_image_mode": static}))
"""


def _frames(max_frames: int) -> Any:
    """BGR 640x480 frames from every sample clip, in clip order (each clip a tracking sequence)."""
    import cv2
    import numpy as np

    frames: list[Any] = []
    for clip in sorted(p for p in (DATA / "videos").iterdir() if p.suffix in (".avi", ".mpg", ".mp4")):
        cap = cv2.VideoCapture(str(clip))
        while len(frames) < max_frames:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(cv2.resize(f, FRAME_WH, interpolation=cv2.INTER_LINEAR))
        cap.release()
    if not frames:
        raise SystemExit(f"bench face: no clips under {DATA / 'videos'}")
    return np.stack(frames)


def _ms(samples: Sequence[float]) -> dict[str, float]:
    xs = sorted(samples)
    return {
        "median_ms": 1e3 * statistics.median(xs),
        "mean_ms": 1e3 * statistics.fmean(xs),
        "p90_ms": 1e3 * xs[int(0.9 * (len(xs) - 1))],
    }


def _timed(fn: Callable[[], object], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


RUNTIMES = {
    "auto": "torch, each network's path chosen by measurement (the default; models/path_choice.py)",
    "native": "the attention mesh and the detector each as one native operator (native_kernels = native)",
    "blocks": "the eager modules with native blocks (native_kernels = blocks)",
    "torch": "torch operators only (native_kernels = torch)",
    "litert": "same pipeline, nets on LiteRT/XNNPACK",
}
# (runtime, landmark model, face mode) of our variants; the first is the default face stage. "native@L" and
# "blocks@L" run the native kernels at instruction-set level L (a worker with HMVFAS_ISA=L), one per level this
# CPU runs (path_variants)
VARIANTS: tuple[tuple[str, str, str], ...] = (
    ("auto", "attention", "tracking"),
    ("auto", "attention", "per_frame"),
    ("auto", "facemesh", "tracking"),
    ("auto", "facemesh", "per_frame"),
    ("litert", "facemesh", "tracking"),
)


def path_variants(levels: Sequence[str]) -> list[tuple[str, str, str]]:
    """The default face stage (attention mesh, tracking) on every forced path: native and blocks at each level
    (best first), then torch's operators; and the per_frame mode (the detector on every frame) on the native
    path at each level (the mesh and the detector each one native operator)."""
    forced = [f"{path}@{level}" for level in levels for path in ("native", "blocks")] + ["torch"]
    tracking = [(runtime, "attention", "tracking") for runtime in forced]
    return tracking + [(f"native@{level}", "attention", "per_frame") for level in levels]


def _runtime_env(runtime: str, env: dict[str, str]) -> dict[str, str]:
    """The worker's environment: ``HMVFAS_ISA`` set to the level of a runtime pinned to one; otherwise the
    caller's ``HMVFAS_ISA`` (a ceiling: ``HMVFAS_ISA=x86-64-v3`` benches the default stage as an AVX2 CPU runs it)
    is kept."""
    out = dict(env)
    _, _, level = runtime.partition("@")
    if level:
        out["HMVFAS_ISA"] = level
    return out


def _ours_worker(
    frames_path: str,
    cores: int,
    threads: int,
    refine_eyes: bool = True,
    runtime: str = "auto",
    landmark_model: str = "attention",
    mode: str = "tracking",
) -> dict[str, Any]:
    os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:cores]))
    import cv2
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    cv2.setNumThreads(1)  # the crops are 192x192: OpenCV's thread pool costs more than it saves
    from dms.face import FaceStage, FaceStageConfig
    from models import detection as det
    from models import iris as iris_mod
    from models import roi as roi_mod
    from models.pipeline import TorchBackend
    from models.roi import roi_from_landmarks

    frames = np.load(frames_path)
    path = runtime.partition("@")[0]  # auto | native | blocks | torch | litert
    backend: Any
    if runtime == "litert":
        from models.litert import LiteRtBackend

        backend = LiteRtBackend(num_threads=threads)
    else:
        backend = TorchBackend("cpu", native=path != "torch")
    if not refine_eyes and landmark_model == "attention":
        landmark_model = "facemesh"  # the attention mesh always refines
    kernels = path if path in ("native", "blocks", "torch") else "auto"
    config = FaceStageConfig(refine_eyes=refine_eyes, native_kernels=kernels, landmark_model=landmark_model)
    stage = FaceStage(config, backend=backend)
    pipe = stage.pipeline
    per_frame = mode == "per_frame"
    for f in frames[:WARMUP]:
        stage.process(f)
    stage.reset()
    step, found, detector_runs = [], 0, 0
    for f in frames:
        t = time.perf_counter()
        if per_frame:
            stage.reset()  # as the dms pipeline's per_frame face mode: every frame starts afresh
        r = stage.process(f)
        step.append(time.perf_counter() - t)
        found += r.face_present
        detector_runs += r.detector_ran
    # components, on a frame with a face, repeated
    f = frames[0]
    d = pipe.detect(f)[0]
    roi = roi_mod.roi_from_keypoints(d.box_xyxy, d.keypoints)
    roi = roi_from_landmarks(pipe.landmarks(f, roi).landmarks)
    rgb, _ = det.letterbox(f)
    x_det = det.to_input_tensor(rgb, -1.0, 1.0)
    attention = landmark_model == "attention"
    crop = roi_mod.crop_mediapipe if attention else roi_mod.crop
    patch = crop(f, roi)
    x_mesh = det.to_input_tensor(patch, 0.0, 1.0)
    att = getattr(pipe, "attention", None)

    def mesh_net() -> Any:
        return att.attention_mesh(x_mesh)[0][0] if att is not None else backend.mesh(x_mesh)[0]

    raw = mesh_net()
    n = 200
    parts = {
        "detector_total": _timed(lambda: pipe.detect(f), n),
        "detector_net": _timed(lambda: backend.detector(x_det), n),
        "detector_pre": _timed(lambda: det.to_input_tensor(det.letterbox(f)[0], -1.0, 1.0), n),
        "landmarks_total": _timed(lambda: pipe.landmarks(f, roi), n),
        "landmarks_net": _timed(mesh_net, n),
        "crop_warpaffine": _timed(lambda: crop(f, roi), n),
        "to_tensor": _timed(lambda: det.to_input_tensor(patch, 0.0, 1.0), n),
        "project_and_next_roi": _timed(lambda: roi_from_landmarks(roi_mod.project_landmarks(raw, roi)), n),
    }
    refiner = stage.refiner
    if refiner is not None:
        mesh_lm = pipe.landmarks(f, roi).landmarks
        x_iris = iris_mod.eye_crops(f, iris_mod.eye_rois(mesh_lm))
        parts["iris_refine_total"] = _timed(lambda: refiner.refine(f, mesh_lm), n)
        parts["iris_net"] = _timed(lambda: refiner.backend.iris(x_iris), n)
    profile_top: list[tuple[str, float]] = []
    if runtime != "litert":
        from torch.profiler import ProfilerActivity, profile

        net = att.net if att is not None else backend.facemesh
        with torch.inference_mode(), profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(30):
                net(torch.from_numpy(x_mesh).permute(0, 3, 1, 2))
        total = sum(e.self_cpu_time_total for e in prof.key_averages())
        top = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:6]
        profile_top = [(e.key, round(100.0 * e.self_cpu_time_total / total, 1)) for e in top]
    return {
        "runtime": runtime,
        "landmark_model": landmark_model,
        "mode": mode,
        "native": getattr(getattr(backend, "native_status", None), "available", False),
        "face_stage": stage.path_record(),
        "step": _ms(step),
        "step_s": step,
        "found": found,
        "frames": len(frames),
        "detector_runs": detector_runs,
        "parts": {k: _ms(v) for k, v in parts.items()},
        "facemesh_profile": profile_top,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }


def _batch_worker(frames_path: str, cores: int, threads: int, batches: Sequence[int], device: str) -> dict[str, Any]:
    """Recorded-file throughput of the default face stage (the attention mesh), frames/s of whole passes over the
    frames (wall time, and frames per CPU second of the process; 3 interleaved passes per variant, best kept):

    - ``tracking``: the default face mode frame by frame (``FaceStage.process``, reset once per pass): what
      ``hmvfas dms FILE`` runs; the reference of the ratios;
    - ``per_frame`` batch B: the per_frame face mode (detector on every frame), B = 1 frame by frame
      (``process`` after ``reset``), else ``BatchedFaceStage`` on consecutive chunks of B frames;
    - ``lockstep`` B (a folder run's default, dms/batch/lockstep.py): the frames split into B "videos", each tracked on
      its own ``FaceStage`` in a thread, their network calls batched across the videos (``[pipeline]
      batch_videos``)."""
    os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:cores]))
    import cv2
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    cv2.setNumThreads(1)
    from dms.batch.face_batch import BatchedFaceStage
    from dms.batch.lockstep import Lockstep, LockstepAttention, LockstepBackend, lockstep_networks
    from dms.face import FaceStage, FaceStageConfig
    from models.attention import AttentionPipeline
    from models.pipeline import TorchBackend

    frames = list(np.load(frames_path))
    backend = TorchBackend(device)
    stage = FaceStage(FaceStageConfig(), device=device, backend=backend)
    batched = BatchedFaceStage(stage)
    pipeline = stage.pipeline
    assert isinstance(pipeline, AttentionPipeline)

    stage.reset()
    detector_runs = sum(stage.process(f).detector_ran for f in frames)

    def sync() -> None:
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    def tracking_pass() -> tuple[float, int]:
        stage.reset()
        t = time.perf_counter()
        found = sum(stage.process(f).face_present for f in frames)
        sync()
        return time.perf_counter() - t, found

    def per_frame_pass(size: int) -> tuple[float, int]:
        found = 0
        t = time.perf_counter()
        if size == 1:
            for f in frames:
                stage.reset()
                found += stage.process(f).face_present
        else:
            for i in range(0, len(frames), size):
                found += sum(r.face_present for r in batched.process_batch(frames[i : i + size]))
        sync()
        return time.perf_counter() - t, found

    def lockstep_pass(size: int) -> tuple[float, int]:
        length = len(frames) // size
        videos = [frames[v * length : (v + 1) * length] for v in range(size)]
        lock = Lockstep(size, lockstep_networks(backend, pipeline.attention))
        stages = [
            FaceStage(
                stage.config,
                backend=LockstepBackend(lock, backend),
                attention_backend=LockstepAttention(lock),
                input_crops=pipeline.input_crops,
            )
            for _ in range(size)
        ]
        found = [0] * size

        def work(v: int) -> None:
            try:
                found[v] = sum(stages[v].process(f).face_present for f in videos[v])
            finally:
                lock.leave()

        threads = [threading.Thread(target=work, args=(v,)) for v in range(size)]
        t = time.perf_counter()
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        sync()
        return time.perf_counter() - t, sum(found)

    variants: dict[str, Any] = {"tracking": tracking_pass}
    for size in batches:
        variants[f"per_frame/{size}"] = lambda n=size: per_frame_pass(n)
    for size in batches:
        if size > 1:
            variants[f"lockstep/{size}"] = lambda n=size: lockstep_pass(n)
    for size in batches:  # warm-up (allocator, oneDNN primitive caches, CUDA kernels)
        batched.process_batch(frames[: max(size, 2)])
    passes: dict[str, list[float]] = {v: [] for v in variants}
    cpu: dict[str, list[float]] = {v: [] for v in variants}
    found: dict[str, int] = {}
    counted: dict[str, int] = {}
    for _ in range(3):
        for name, fn in variants.items():
            c0 = time.process_time()
            wall, found[name] = fn()
            cpu[name].append(time.process_time() - c0)  # all threads of this process
            passes[name].append(wall)
            size = int(name.split("/")[1]) if name.startswith("lockstep") else 1
            counted[name] = len(frames) // size * size
    return {
        "device": device,
        "frames": len(frames),
        "fps": {v: counted[v] / min(w) for v, w in passes.items()},
        "fps_per_pass": {v: [counted[v] / x for x in w] for v, w in passes.items()},
        "cpu_fps": {v: counted[v] / min(c) for v, c in cpu.items()},
        "found": found,
        "counted": counted,
        "detector_runs_tracking": detector_runs,
        "native": backend.native_status.available,
    }


def _register_fakes() -> None:
    """Shape-only ("fake") forms of the native operators, which torch.export needs to trace through them."""
    import torch

    def depthwise(rows: Any, taps: Any, bias: Any, size: int, stride: int, pad_before: int, out_size: int) -> Any:
        return rows.new_empty((rows.shape[0] // (size * size) * out_size * out_size, rows.shape[1]))

    def bias_prelu(x: Any, bias: Any, slope: Any) -> Any:
        return x

    def blaze(rows: Any, taps: Any, dw_bias: Any, pw_weight: Any, *args: Any) -> Any:
        size, stride = args[2], args[3]
        n = rows.shape[0] // (size * size) * (size // stride) ** 2
        return rows.new_empty((n, pw_weight.shape[0]))

    def iris(
        rows: Any, reduce_weight: Any, rb: Any, rs: Any, taps: Any, db: Any, expand_weight: Any, *args: Any
    ) -> Any:
        size, down = args[2], args[3]
        out = size // 2 if down else size
        return rows.new_empty((rows.shape[0] // (size * size) * out * out, expand_weight.shape[0]))

    for name, fn in (
        ("depthwise3x3", depthwise),
        ("bias_prelu_", bias_prelu),
        ("blaze_block", blaze),
        ("iris_block", iris),
    ):
        torch.library.register_fake(f"hmvfas::{name}", fn)


def _nets_worker(cores: int, threads: int, compile_too: bool) -> dict[str, Any]:
    """Per network, ms per sample at batch 1 and 8 (thread CPU time, best of 5 interleaved rounds) for each way
    of running it: eager + native kernels (the default), eager on torch's operators (the fallback), the
    torch.export program of the native module (ExportedProgram.module()), TorchScript trace + freeze of the
    native module (deprecated in torch 2.13: the old default, for comparison only; its warnings are shown), and
    with ``compile_too`` torch.compile (inductor; torch's operators, as inductor cannot see into the native
    ones; needs a C++ compiler at run time)."""
    os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:cores]))
    import torch

    torch.set_num_threads(threads)
    from models import native
    from models.loading import load_model

    native.ensure_loaded()
    _register_fakes()
    sizes = {"blazeface_short": 128, "facemesh": 192, "iris_landmark": 64}
    out: dict[str, Any] = {}
    for key, s in sizes.items():
        fast, plain = load_model(key, "cpu"), load_model(key, "cpu")
        native.enable(fast)
        x = torch.rand(8, 3, s, s).contiguous(memory_format=torch.channels_last)
        variants: dict[str, Callable[[Any], Any]] = {"eager + native (default)": fast, "eager, torch operators": plain}
        if key == "blazeface_short":
            from models.blazeface import BlazeFace
            from models.blazeface_native import NativeBlazeFace

            variants["one native operator"] = NativeBlazeFace(cast(BlazeFace, fast)).run
        setup: dict[str, float] = {}
        with torch.inference_mode():
            t = time.perf_counter()
            batch = torch.export.Dim("batch", min=1, max=64)
            variants["torch.export (native)"] = torch.export.export(
                fast, (x[:2],), dynamic_shapes=({0: batch},), strict=False
            ).module()
            setup["torch.export (native)"] = time.perf_counter() - t
            t = time.perf_counter()
            variants["TorchScript trace+freeze (native; deprecated)"] = torch.jit.freeze(
                torch.jit.trace(fast, x[:1])  # type: ignore[no-untyped-call]
            )
            setup["TorchScript trace+freeze (native; deprecated)"] = time.perf_counter() - t
            if compile_too:
                compiled = torch.compile(plain, dynamic=False)
                t = time.perf_counter()
                compiled(x[:1])
                compiled(x)
                variants["torch.compile (torch operators)"] = compiled
                setup["torch.compile (torch operators)"] = time.perf_counter() - t
            best: dict[str, dict[str, float]] = {name: {} for name in variants}
            for _ in range(5):
                for n in (1, 8):
                    xx = x[:n]
                    reps = 24 // n
                    for name, net in variants.items():
                        net(xx)
                        t = time.thread_time()
                        for _ in range(reps):
                            net(xx)
                        ms = (time.thread_time() - t) * 1e3 / reps / n
                        prev = best[name].get(str(n), float("inf"))
                        best[name][str(n)] = min(prev, ms)
        out[key] = {"ms_per_sample": best, "setup_s": setup}
    return {"nets": out, "threads": torch.get_num_threads()}


def ensure_mediapipe_venv(install: bool) -> Path | None:
    """The benchmark venv's python, creating it on first use (needs PyPI); None when unavailable."""
    python = MP_VENV / "bin" / "python"
    probe = [str(python), "-c", f"import mediapipe, sys; sys.exit(mediapipe.__version__ != '{MP_VERSION}')"]
    if python.exists() and subprocess.run(probe, capture_output=True, check=False).returncode == 0:
        return python
    if not install:
        return None
    print(f"creating {MP_VENV} with mediapipe=={MP_VERSION} (first run only) ...", flush=True)
    steps = [
        [sys.executable, "-m", "venv", str(MP_VENV)],
        [
            str(python),
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            f"mediapipe=={MP_VERSION}",
        ],
    ]
    for cmd in steps:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["?"])[-1]
            print(f"bench face: could not set up MediaPipe ({' '.join(cmd[:3])} ...): {last}")
            return None
    return python


def _run_json(cmd: list[str], env: dict[str, str]) -> dict[str, Any]:
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=ROOT, env=env)
    if proc.returncode != 0:
        raise RuntimeError((proc.stderr.strip().splitlines() or ["worker failed"])[-1])
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_face", description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=300, help="frames to time (default 300)")
    parser.add_argument("--cores", default="1,2", help="comma-separated core counts (default 1,2)")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds per side, best kept (default 3)")
    parser.add_argument("--no-mediapipe", action="store_true", help="skip the MediaPipe side")
    parser.add_argument("--no-install", action="store_true", help="do not create the MediaPipe venv")
    parser.add_argument(
        "--no-refine-eyes",
        action="store_true",
        help="both sides without eye refinement (ours refine_eyes=false, MediaPipe refine_landmarks=False)",
    )
    parser.add_argument(
        "--batch",
        default="1,8,16,32",
        help="batch sizes of the recorded-file throughput run on 1 core (default 1,8,16,32; 1 = frame by frame)",
    )
    parser.add_argument("--no-batch", action="store_true", help="skip the recorded-file (batched) throughput run")
    parser.add_argument("--no-nets", action="store_true", help="skip the per-network runtime comparison")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile in the network comparison")
    parser.add_argument("--worker", choices=["ours", "batch", "nets"], help=argparse.SUPPRESS)
    parser.add_argument("--device", default="cpu", help=argparse.SUPPRESS)
    parser.add_argument("--threads", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--frames-file", help=argparse.SUPPRESS)
    parser.add_argument("--refine", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--runtime", default="auto", help=argparse.SUPPRESS)
    parser.add_argument("--landmark-model", default="attention", help=argparse.SUPPRESS)
    parser.add_argument("--mode", default="tracking", help=argparse.SUPPRESS)
    parser.add_argument(
        "--no-alternatives",
        action="store_true",
        help="only the default face stage (no forced paths, per_frame, FaceMesh or LiteRT runs)",
    )
    parser.add_argument(
        "--paths-only",
        action="store_true",
        help="only the default face stage and the same on every forced path (native and blocks at each "
        "instruction-set level this CPU runs, torch's operators)",
    )
    parser.add_argument(
        "--levels",
        help="comma-separated instruction-set levels of the forced native paths (default: every level this CPU "
        "runs, models.native.runnable_isas)",
    )
    args = parser.parse_args(list(argv) if argv is not None else [])
    if args.worker == "batch":
        batches = [int(b) for b in args.batch.split(",")]
        print(json.dumps(_batch_worker(args.frames_file, int(args.cores), args.threads or 1, batches, args.device)))
        return 0
    if args.worker == "nets":
        print(json.dumps(_nets_worker(int(args.cores), args.threads or 1, args.compile)))
        return 0
    if args.worker:
        threads = args.threads or int(args.cores)
        result = _ours_worker(
            args.frames_file, int(args.cores), threads, bool(args.refine), args.runtime, args.landmark_model, args.mode
        )
        print(json.dumps(result))
        return 0
    import numpy as np

    from models import native

    cores = [int(c) for c in args.cores.split(",")]
    available = len(os.sched_getaffinity(0))
    levels = args.levels.split(",") if args.levels else list(native.runnable_isas())
    mp_python = None if args.no_mediapipe else ensure_mediapipe_venv(not args.no_install)
    refine = "0" if args.no_refine_eyes else "1"
    report: dict[str, Any] = {
        "frame_wh": FRAME_WH,
        "cores_available": available,
        "refine_eyes": refine == "1",
        "cpu": _cpu_model(),
        "levels": levels,
        "runs": {},
    }
    ours_cmd = [sys.executable, "-m", "bench.bench_face", "--worker", "ours", "--frames-file"]
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        frames_file = str(Path(tmp) / "frames.npy")
        np.save(frames_file, _frames(args.frames))
        for c in cores:
            if c > available:
                print(f"skipping {c} cores: only {available} available")
                continue
            # on c cores torch runs with c threads, and (c > 1) also with 1 thread: these nets are small; the
            # alternatives (torch operators only, LiteRT) with c threads
            variants = [(*VARIANTS[0], c)] + ([(*VARIANTS[0], 1)] if c > 1 else [])
            if not args.no_alternatives:
                variants += [(*v, c) for v in path_variants(levels)]
            if not args.no_alternatives and not args.paths_only:
                variants += [(*v, c) for v in VARIANTS[1:]]
            if refine == "0":  # without refinement only FaceMesh applies
                variants = list(dict.fromkeys((r, "facemesh", m, t) for r, _lm, m, t in variants))
            # interleave ours and MediaPipe, several rounds, and keep each side's best round: the machine may
            # be shared, and the best round is the least disturbed one
            ours_runs: dict[tuple[str, str, str, int], list[dict[str, Any]]] = {v: [] for v in variants}
            mp_runs: list[dict[str, Any]] = []
            mp_static_runs: list[dict[str, Any]] = []
            batch_devices = ["cpu"] + (["cuda"] if c == 1 and _cuda_available() else [])
            batch_runs: dict[str, list[dict[str, Any]]] = {d: [] for d in batch_devices}
            nets_runs: list[dict[str, Any]] = []
            for _ in range(args.rounds):
                if c == 1 and not args.no_batch and refine == "1":
                    for device in batch_devices:
                        cmd = [sys.executable, "-m", "bench.bench_face", "--worker", "batch", "--frames-file"]
                        cmd += [frames_file, "--cores", "1", "--threads", "1", "--batch", args.batch]
                        batch_runs[device].append(_run_json(cmd + ["--device", device], env))
                if c == 1 and not args.no_nets:
                    cmd = [sys.executable, "-m", "bench.bench_face", "--worker", "nets", "--cores", "1"]
                    nets_runs.append(_run_json(cmd + ["--threads", "1"] + (["--compile"] if args.compile else []), env))
                for runtime, model, mode, t in variants:
                    cmd = ours_cmd + [frames_file, "--cores", str(c), "--threads", str(t), "--refine", refine]
                    cmd += ["--runtime", runtime, "--landmark-model", model, "--mode", mode]
                    ours_runs[(runtime, model, mode, t)].append(_run_json(cmd, _runtime_env(runtime, env)))
                if mp_python is not None:
                    for mode_arg, runs_list in (("video", mp_runs), ("static", mp_static_runs)):
                        mp = _run_json([str(mp_python), "-c", MP_WORKER, frames_file, str(c), refine, mode_arg], env)
                        mp["step"] = _ms(mp["step_s"])
                        runs_list.append(mp)
            best_mp = min(mp_runs, key=lambda r: r["step"]["median_ms"]) if mp_runs else None
            if any(batch_runs.values()):
                report["recorded_throughput"] = _throughput(batch_runs, mp_runs)
            if nets_runs:
                report["nets"] = _best_nets(nets_runs)
            best_static = min(mp_static_runs, key=lambda r: r["step"]["median_ms"]) if mp_static_runs else None
            for (runtime, model, mode, t), runs in ours_runs.items():
                ours = min(runs, key=lambda r: r["step"]["median_ms"])
                run: dict[str, Any] = {
                    "cores": c,
                    "threads": t,
                    "runtime": runtime,
                    "landmark_model": model,
                    "mode": mode,
                    "ours": ours,
                    "rounds": args.rounds,
                }
                run["ours_step_median_ms_per_round"] = [r["step"]["median_ms"] for r in runs]
                if best_mp is not None:
                    run["mediapipe"] = best_mp
                    run["mediapipe_step_median_ms_per_round"] = [r["step"]["median_ms"] for r in mp_runs]
                    run["fps_ratio"] = best_mp["step"]["median_ms"] / ours["step"]["median_ms"]
                    run["fps_ratio_mean_based"] = best_mp["step"]["mean_ms"] / ours["step"]["mean_ms"]
                if best_static is not None:
                    run["mediapipe_static"] = best_static
                    run["fps_ratio_vs_static"] = best_static["step"]["median_ms"] / ours["step"]["median_ms"]
                suffix = "" if runtime == "auto" else f", {runtime}"
                default = " (DEFAULT)" if (runtime, model, mode) == VARIANTS[0] else ""
                report["runs"][f"{c} cores, {t} threads, {model}, {mode}{suffix}{default}"] = run
    _print(report)
    for run in report["runs"].values():
        run["ours"].pop("step_s", None)
        run.get("mediapipe", {}).pop("step_s", None)
        run.get("mediapipe_static", {}).pop("step_s", None)
    atomic_write(RESULTS, json.dumps(report, indent=2) + "\n")
    print(f"\nwritten {RESULTS.relative_to(ROOT)}")
    return 0


def _cuda_available() -> bool:
    import torch

    return torch.cuda.is_available()


def _throughput(batch_runs: dict[str, list[dict[str, Any]]], mp_runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Best frames/s per device and variant over the rounds, against our frame-by-frame tracking (the default)
    and MediaPipe's refined frames/s (its best round's frames / total step time: throughput, so means)."""
    out: dict[str, Any] = {"devices": {}}
    mp_fps = max((len(r["step_s"]) / sum(r["step_s"]) for r in mp_runs), default=None)
    out["mediapipe_fps"] = mp_fps
    for device, runs in batch_runs.items():
        if not runs:
            continue
        names = list(runs[0]["fps"])
        best = {v: max(r["fps"][v] for r in runs) for v in names}
        entry: dict[str, Any] = {
            "fps": best,
            "fps_per_round": {v: [r["fps"][v] for r in runs] for v in names},
            "vs_tracking": {v: best[v] / best["tracking"] for v in names},
            "cpu_fps": {v: max(r["cpu_fps"][v] for r in runs) for v in names},
            "found": runs[-1]["found"],
            "counted": runs[-1]["counted"],
            "frames": runs[-1]["frames"],
            "detector_runs_tracking": runs[-1]["detector_runs_tracking"],
            "native": runs[-1]["native"],
        }
        if mp_fps is not None and device == "cpu":
            entry["vs_mediapipe"] = {v: x / mp_fps for v, x in best.items()}
        out["devices"][device] = entry
    return out


def _best_nets(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per network and variant, the best ms per sample over the rounds."""
    out: dict[str, Any] = {}
    for key in runs[0]["nets"]:
        variants = runs[0]["nets"][key]["ms_per_sample"]
        out[key] = {
            name: {n: min(r["nets"][key]["ms_per_sample"][name][n] for r in runs) for n in variants[name]}
            for name in variants
        }
        out[key]["setup_s"] = runs[-1]["nets"][key]["setup_s"]
    return out


def _fmt(values: list[float]) -> str:
    return "/".join(f"{v:.2f}" for v in values)


def _print_throughput(report: dict[str, Any]) -> None:
    tp = report.get("recorded_throughput")
    if tp:
        mp = tp.get("mediapipe_fps")
        print("\n--- recorded-file throughput, default face stage (attention mesh), 1 core, frames/s ---")
        print("best of the rounds [per round]; tracking = the default, frame by frame (hmvfas dms FILE);")
        print("per_frame/B = detector on every frame, B frames per network call (1 = frame by frame);")
        print("lockstep/B = B videos each tracked in a thread, the networks batched across them (hmvfas dms FOLDER)")
        for device, e in tp["devices"].items():
            kernels = "" if device != "cpu" else (" (native kernels)" if e["native"] else " (NATIVE KERNELS NOT BUILT)")
            detector = e["detector_runs_tracking"]
            print(f"{device}{kernels}: {e['frames']} frames, tracking ran the detector on {detector}")
            for v, fps in e["fps"].items():
                rounds = "/".join(f"{x:.0f}" for x in e["fps_per_round"][v])
                vs_mp = f", {e['vs_mediapipe'][v]:.2f}x MediaPipe" if "vs_mediapipe" in e else ""
                face = f"face {e['found'][v]}/{e['counted'][v]}"
                cpu = e["cpu_fps"][v] / e["cpu_fps"]["tracking"]
                print(f"  {v:13s} {fps:7.1f} [{rounds}]  {e['vs_tracking'][v]:.2f}x tracking{vs_mp}; {face}")
                print(f"  {'':13s} {e['cpu_fps'][v]:7.1f} frames per CPU second, {cpu:.2f}x tracking's")
        if mp:
            print(f"MediaPipe face_mesh refine_landmarks (video mode, tracking): {mp:.1f} frames/s (goal: >= 3x)")
    nets = report.get("nets")
    if nets:
        print("\n--- per network, ms per sample (1 thread, thread CPU time, best of the rounds): batch 1 / batch 8 ---")
        for key, variants in nets.items():
            print(key)
            for name, ms in variants.items():
                if name == "setup_s":
                    continue
                setup = variants["setup_s"].get(name)
                extra = f"  (setup {setup:.1f} s)" if setup is not None else ""
                print(f"  {name:48s} {ms['1']:6.3f} / {ms['8']:6.3f}{extra}")


def _label(entry: dict[str, Any]) -> str:
    """``native@x86-64-v4`` from a face_stage network record."""
    return str(entry["path"]) + (f"@{entry['isa']}" if entry.get("isa") else "")


def _cpu_model() -> str:
    from models.path_choice import cpu_identity

    return cpu_identity()[0]


def _print_table(report: dict[str, Any]) -> None:
    """One line per variant: median ms per frame, fps ratio to MediaPipe's video step and to our default."""
    runs = report["runs"]
    if not runs:
        return
    print(f"\n--- side by side ({report.get('cpu', '?')}; levels {', '.join(report.get('levels', []))}) ---")
    print(f"{'variant':58s} {'ms/frame':>9s} {'x MediaPipe':>12s} {'x default':>10s}")
    defaults = {
        (r["cores"], r["threads"]): r
        for r in runs.values()
        if (r["runtime"], r["landmark_model"], r["mode"]) == VARIANTS[0]
    }
    for name, run in runs.items():
        ms = run["ours"]["step"]["median_ms"]
        base = defaults.get((run["cores"], run["threads"]))
        vs_mp = f"{run['fps_ratio']:.2f}x" if "fps_ratio" in run else "-"
        vs_default = f"{base['ours']['step']['median_ms'] / ms:.2f}x" if base else "-"
        print(f"{name:58s} {ms:9.2f} {vs_mp:>12s} {vs_default:>10s}")
    mp = next((r["mediapipe"] for r in runs.values() if "mediapipe" in r), None)
    if mp is not None:
        print(f"{'MediaPipe ' + mp['version'] + ' face_mesh (video mode)':58s} {mp['step']['median_ms']:9.2f}")


def _print(report: dict[str, Any]) -> None:
    _print_throughput(report)
    w, h = report["frame_wh"]
    eyes = "with" if report.get("refine_eyes", True) else "without"
    print(f"face stage on {w}x{h} frames (sample clips resized), {eyes} eye refinement; median ms per frame [mean]")
    for c, run in report["runs"].items():
        o = run["ours"]
        p = o["parts"]
        kind = run.get("runtime", "auto")
        path, _, level = kind.partition("@")
        runtime = RUNTIMES.get(path, kind) + (f", kernels {level}" if level else "")
        if kind != "litert":
            missing = path != "torch" and not o.get("native")
            runtime += f" (torch {o['torch']}{', NATIVE KERNELS NOT BUILT' if missing else ''})"
        if o.get("face_stage"):
            chosen = ", ".join(f"{k} {_label(v)}" for k, v in o["face_stage"]["networks"].items())
            runtime += f"; runs {chosen} ({o['face_stage']['chosen_by']})"
        print(f"\n--- {c}: {runtime}; MediaPipe on the same cores ---")
        print(f"{'detector (letterbox+net+decode+NMS)':44s} {p['detector_total']['median_ms']:7.2f}")
        print(f"{'  net only':44s} {p['detector_net']['median_ms']:7.2f}")
        print(f"{'landmarks (crop+net+refine+project)':44s} {p['landmarks_total']['median_ms']:7.2f}")
        print(f"{'  net only':44s} {p['landmarks_net']['median_ms']:7.2f}")
        print(f"{'  warpAffine crop + RGB':44s} {p['crop_warpaffine']['median_ms']:7.2f}")
        print(f"{'  uint8 -> float tensor':44s} {p['to_tensor']['median_ms']:7.2f}")
        print(f"{'  project + next ROI':44s} {p['project_and_next_roi']['median_ms']:7.2f}")
        print(f"{'landmark model, face mode':44s} {run.get('landmark_model')}, {run.get('mode')}")
        if "iris_refine_total" in p:
            print(f"{'eye refinement (2 crops+iris net+merge)':44s} {p['iris_refine_total']['median_ms']:7.2f}")
            print(f"{'  iris net only (both eyes, batch 2)':44s} {p['iris_net']['median_ms']:7.2f}")
        st = o["step"]
        print(
            f"{'whole detect-or-track step (ours)':44s} {st['median_ms']:7.2f} [{st['mean_ms']:.2f}]"
            f"  face {o['found']}/{o['frames']}, detector on {o['detector_runs']} frames"
        )
        if "mediapipe" in run:
            m = run["mediapipe"]
            refined = " refine_landmarks" if m.get("refine_landmarks") else " video mode"
            print(
                f"{'MediaPipe ' + m['version'] + ' face_mesh' + refined:44s} {m['step']['median_ms']:7.2f} "
                f"[{m['step']['mean_ms']:.2f}]  face {m['found']}/{m['frames']}"
            )
            print(
                f"fps ratio ours / MediaPipe: {run['fps_ratio']:.2f}x from medians, "
                f"{run['fps_ratio_mean_based']:.2f}x from means  (goal >= 1.0x); "
                f"best of {run['rounds']} rounds, "
                f"step medians ours {_fmt(run['ours_step_median_ms_per_round'])}, "
                f"MediaPipe {_fmt(run['mediapipe_step_median_ms_per_round'])} ms"
            )
        if "mediapipe_static" in run:
            m = run["mediapipe_static"]
            print(
                f"{'MediaPipe static_image_mode (det every frame)':44s} {m['step']['median_ms']:7.2f} "
                f"[{m['step']['mean_ms']:.2f}]  face {m['found']}/{m['frames']}; ours / static "
                f"{run['fps_ratio_vs_static']:.2f}x"
            )
        if o["facemesh_profile"]:
            print("landmark net profile (self CPU %): " + ", ".join(f"{k} {v}" for k, v in o["facemesh_profile"]))
    _print_table(report)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
