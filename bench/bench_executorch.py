"""ExecuTorch + XNNPACK as a candidate runtime of the face networks, against our native operators (issue 20 item 4).

``python -m bench.bench_executorch [--install]`` (``--help`` for the options). ExecuTorch lives in a
benchmark-only virtual environment, ``.cache/venv-bench-executorch`` (created by ``--install``: ``python -m venv``,
then ``pip install torch==<this venv's torch> executorch==EXECUTORCH_VERSION safetensors opencv-python-headless
ninja``; ~1.7 GB with its torch, of which executorch and its required dependencies ~620 MB), never a dependency of
the project. The measurement runs there as one worker process (``--worker``), which imports this repository's
``models`` package, so that ExecuTorch and the native operators run in the same process, interleaved:

1. real inputs: the first ``--frames`` frames of ``--clip`` (640x480), the face found by BlazeFace on the first and
   tracked from the landmarks after that (the eager modules on torch's operators), giving the attention mesh's
   192x192 crops and BlazeFace's 128x128 letterboxed inputs as the face stage makes them;
2. the programs: the attention mesh with the refinement merge and BlazeFace rebuilt as plain modules from the
   project's weights (bench/plain_nets.py), ``torch.export`` with a dynamic batch 1-15, lowered with the XNNPACK
   partitioner, written as ``.pte`` files under ``.cache/executorch/`` (keyed by the weights, the rebuild's
   source and the versions; ``--rebuild`` redoes them);
3. accuracy: every output of every real input against the eager module on torch's operators (max abs difference,
   landmarks in 192-px crop px, detector regressors in 128-px input px, logits);
4. timing on one core (``--core``, the worker's CPU affinity), torch and XNNPACK on one thread (ExecuTorch's
   threadpool reset to 1): per candidate and round, one untimed call, then ``--calls`` calls on the real inputs,
   candidates interleaved within every round, ``--rounds`` rounds; the thread CPU time per sample (the process's
   CPU time is recorded too: equal when nothing runs on another thread), median over the rounds. Every candidate
   is called as the face stage calls it, numpy NHWC in and numpy out: the attention mesh at batch 1 and 8
   (``--batches``) on our one native operator (``TorchAttentionBackend.attention_mesh``) at every native level
   this CPU runs (or ``--levels``) and as the ExecuTorch program; BlazeFace at batch 1
   (``TorchBackend.detector_batch``) on each of the detector's native paths at each level (``blocks``, and
   ``native`` in a tree whose detector is one native operator), on torch's operators, and as the program.

The report (also ``bench/results/executorch.json``) gives ms per sample, each candidate's ratio to ExecuTorch
(> 1: slower than ExecuTorch) and the accuracy. Without the venv (and without ``--install``) it says so and exits 0.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from control.infra.atomic import atomic_write

ROOT = Path(__file__).resolve().parents[1]
ET_VENV = ROOT / ".cache" / "venv-bench-executorch"
PTE_DIR = ROOT / ".cache" / "executorch"
RESULTS = ROOT / "bench" / "results" / "executorch.json"
EXECUTORCH_VERSION = "1.5.1"
CLIP = ROOT / "sample_videos" / "bbaf2n.mpg"
FRAME_WH = (640, 480)
# the exported programs' dynamic batch bound (torch.export Dim max): ExecuTorch's memory plan takes it as exclusive,
# so the programs run batches of 1..MAX_BATCH - 1 (16 fails to resize the input, measured with 1.5.1)
MAX_BATCH = 16


def _torch_version() -> str:
    from importlib import metadata

    return metadata.version("torch").split("+")[0]


def ensure_venv(install: bool) -> Path | None:
    """The ExecuTorch venv's python, created when ``install`` and missing; None when unavailable."""
    python = ET_VENV / "bin" / "python"
    probe = [
        str(python),
        "-c",
        f"import executorch.version as v, sys; sys.exit(v.__version__.split('+')[0] != '{EXECUTORCH_VERSION}')",
    ]
    if python.exists() and subprocess.run(probe, capture_output=True, check=False).returncode == 0:
        return python
    if not install:
        return None
    print(f"creating {ET_VENV} with executorch=={EXECUTORCH_VERSION} (first run only) ...", flush=True)
    pip = [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    steps = [
        [sys.executable, "-m", "venv", str(ET_VENV)],
        [*pip, f"torch=={_torch_version()}"],  # first, pinned: the project's torch (the CPU build)
        [*pip, f"executorch=={EXECUTORCH_VERSION}", "safetensors", "opencv-python-headless", "ninja"],
    ]
    start = time.perf_counter()
    for cmd in steps:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["?"])[-1]
            print(f"bench executorch: could not set up ExecuTorch ({' '.join(cmd[:4])} ...): {last}")
            return None
    print(f"installed in {time.perf_counter() - start:.0f} s", flush=True)
    return python


# ---------------------------------------------------------------------------------------------------- worker


def _real_inputs(clip: Path, frames: int) -> tuple[Any, Any]:
    """(attention crops (F, 192, 192, 3) in [0, 1], detector inputs (F, 128, 128, 3) in [-1, 1]) of the first
    ``frames`` frames of ``clip``: detect on the first frame, track from the landmarks after it."""
    import cv2
    import numpy as np

    from models import detection as det
    from models import roi as roi_mod
    from models.attention import AttentionPipeline, TorchAttentionBackend
    from models.pipeline import TorchBackend

    pipe = AttentionPipeline(TorchBackend("cpu", native=False), TorchAttentionBackend("cpu", native=False))
    cap = cv2.VideoCapture(str(clip))
    crops, dets = [], []
    roi = None
    while len(crops) < frames:
        ok, frame = cap.read()
        if not ok:
            break
        frame = cv2.resize(frame, FRAME_WH, interpolation=cv2.INTER_LINEAR)
        rgb, _ = det.letterbox_mediapipe(frame)
        dets.append(det.to_input_tensor(rgb, -1.0, 1.0)[0])
        if roi is None:
            found = pipe.detect(frame)
            if not found:
                continue
            roi = roi_mod.roi_from_keypoints(found[0].box_xyxy, found[0].keypoints)
        crops.append(roi_mod.crop_mediapipe(frame, roi).astype(np.float32) / np.float32(255.0))
        roi = roi_mod.roi_from_landmarks(pipe.landmarks(frame, roi).landmarks)
    cap.release()
    if not crops:
        raise SystemExit(f"bench executorch: no face found in the first {frames} frames of {clip}")
    return np.stack(crops), np.stack(dets[: len(crops)])


def _program_key(name: str) -> str:
    import executorch.version
    import torch

    from models.loading import read_manifest

    h = hashlib.sha256()
    for part in (
        str(read_manifest()[name]["sha256"]),
        (ROOT / "bench" / "plain_nets.py").read_text(),
        executorch.version.__version__,
        torch.__version__,
        str(MAX_BATCH),
    ):
        h.update(part.encode())
    return h.hexdigest()[:12]


def _export(name: str, plain: Any, example: Any, rebuild: bool) -> tuple[Path, float | None]:
    """The ``.pte`` of ``plain`` (dynamic batch 1..MAX_BATCH - 1, XNNPACK partitions): (path, seconds it took to
    build, None when it was cached)."""
    import torch
    from executorch.backends.xnnpack.partition.xnnpack_partitioner import XnnpackPartitioner
    from executorch.exir import to_edge_transform_and_lower

    path = PTE_DIR / f"{name}-{_program_key(name)}.pte"
    if path.exists() and not rebuild:
        return path, None
    start = time.perf_counter()
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    exported = torch.export.export(plain, (example,), dynamic_shapes={"x_nhwc": {0: batch}})
    program = to_edge_transform_and_lower(exported, partitioner=[XnnpackPartitioner()]).to_executorch()
    PTE_DIR.mkdir(parents=True, exist_ok=True)
    atomic_write(path, bytes(program.buffer))
    return path, time.perf_counter() - start


def _delegates(path: Path) -> int:
    """How many XNNPACK partitions the program holds (the delegate blobs' magic in the flatbuffer)."""
    return path.read_bytes().count(b"XN01")


def _chunked(execute: Callable[[list[Any]], Sequence[Any]], x: Any, size: int = 8) -> list[Any]:
    """A program's outputs on ``x`` run in batches of ``size`` (at most MAX_BATCH - 1), concatenated."""
    import torch

    parts = [execute([x[i : i + size].contiguous()]) for i in range(0, x.shape[0], size)]
    return [torch.cat([p[k] for p in parts]) for k in range(len(parts[0]))]


def _timed_round(fn: Callable[[int], object], calls: int, samples: int) -> tuple[float, float]:
    """One untimed call, then ``calls`` timed ones: (thread CPU ms, process CPU ms) per sample."""
    fn(0)
    t, p = time.thread_time(), time.process_time()
    for i in range(calls):
        fn(i)
    per = 1e3 / (calls * samples)
    return (time.thread_time() - t) * per, (time.process_time() - p) * per


def _interleaved(
    candidates: dict[str, tuple[Callable[[], None], Callable[[int], object]]], rounds: int, calls: int, samples: int
) -> dict[str, dict[str, Any]]:
    """Every candidate (setup, call) timed once per round, in the same order each round."""
    thread: dict[str, list[float]] = {k: [] for k in candidates}
    process: dict[str, list[float]] = {k: [] for k in candidates}
    for _ in range(rounds):
        for name, (setup, call) in candidates.items():
            setup()
            t, p = _timed_round(call, calls, samples)
            thread[name].append(t)
            process[name].append(p)
    return {
        k: {
            "median_ms": statistics.median(thread[k]),
            "min_ms": min(thread[k]),
            "process_median_ms": statistics.median(process[k]),
            "rounds_ms": [round(x, 3) for x in thread[k]],
        }
        for k in candidates
    }


def worker(args: argparse.Namespace) -> dict[str, Any]:
    """The measurement (in the ExecuTorch venv): real inputs, programs, accuracy, interleaved timing."""
    os.sched_setaffinity(0, {args.core})
    import torch

    torch.set_num_threads(1)
    from executorch.extension.pybindings import portable_lib
    from executorch.runtime import Runtime

    portable_lib._unsafe_reset_threadpool(1)  # XNNPACK on the calling thread only

    from bench.plain_nets import PlainAttentionMesh, PlainBlazeFace
    from models import native
    from models.attention import TorchAttentionBackend
    from models.loading import load_model
    from models.pipeline import TorchBackend

    crops_np, dets_np = _real_inputs(Path(args.clip), args.frames)
    crops, dets = torch.from_numpy(crops_np), torch.from_numpy(dets_np)
    n_real = crops.shape[0]

    built: dict[str, float | None] = {}
    mesh_path, built["attention_mesh"] = _export(
        "attention_mesh", PlainAttentionMesh(load_model("attention_mesh")).eval(), crops[:2], args.rebuild
    )
    face_path, built["blazeface_short"] = _export(
        "blazeface_short", PlainBlazeFace(load_model("blazeface_short")).eval(), dets[:2], args.rebuild
    )
    runtime = Runtime.get()
    et_mesh = runtime.load_program(mesh_path).load_method("forward")
    et_face = runtime.load_program(face_path).load_method("forward")
    assert et_mesh is not None and et_face is not None

    # ours, called as the face stage calls them (numpy NHWC in, numpy out): the attention backend on its native
    # operator, the detector backend on each of its paths (``native`` where this tree has the detector as one
    # operator, ``blocks``, ``torch``); the references: the eager modules on torch's operators
    mesh_backend = TorchAttentionBackend("cpu")
    face_backend = TorchBackend("cpu")
    if not mesh_backend.native_status.available:
        raise SystemExit(f"bench executorch: native kernels unavailable: {mesh_backend.native_status.reason}")
    mesh_backend.use_path("native")
    reference = TorchAttentionBackend("cpu", native=False).net
    face_ref = load_model("blazeface_short")  # torch's operators only (native never enabled on it)
    runnable = native.runnable_isas()
    levels = [lv for lv in (args.levels or runnable) if lv in runnable]
    try:
        face_paths = [p for p in face_backend.paths("blazeface_short") if p != "torch"]  # type: ignore[call-arg]
    except TypeError:  # a tree whose TorchBackend.paths takes no network (no native detector)
        face_paths = [p for p in face_backend.paths() if p != "torch"]

    def et_call(method: Any) -> Callable[[Any], tuple[Any, ...]]:
        def call(x: Any) -> tuple[Any, ...]:
            return tuple(o.numpy() for o in method.execute([torch.from_numpy(x)]))

        return call

    et_mesh_np, et_face_np = et_call(et_mesh), et_call(et_face)

    def np_diff(a: Sequence[Any], b: Sequence[Any]) -> list[float]:
        return [float(abs(x.reshape(y.shape) - y).max()) for x, y in zip(a, b, strict=True)]

    accuracy: dict[str, Any] = {}
    with torch.inference_mode():
        ref = [t.numpy() for t in reference(crops.permute(0, 3, 1, 2))]
        fref = [t.numpy() for t in face_ref(dets.permute(0, 3, 1, 2))]
    accuracy["attention_mesh executorch"] = np_diff([o.numpy() for o in _chunked(et_mesh.execute, crops)], ref)
    accuracy["blazeface executorch"] = np_diff([o.numpy() for o in _chunked(et_face.execute, dets)], fref)
    for lv in levels:
        native.select_isa(lv)
        accuracy[f"attention_mesh native@{lv}"] = np_diff(mesh_backend.attention_mesh(crops_np), ref)
        for path in face_paths:
            face_backend.use_path("blazeface_short", path)
            accuracy[f"blazeface {path}@{lv}"] = np_diff(face_backend.detector_batch(dets_np), fref)

    def batches(x: Any, size: int) -> list[Any]:
        return [x[i : i + size].copy() for i in range(0, x.shape[0] - size + 1, size)] or [x[:size].copy()]

    def level(lv: str, face_path: str | None = None) -> Callable[[], None]:
        def setup() -> None:
            native.select_isa(lv)
            if face_path:
                face_backend.use_path("blazeface_short", face_path)

        return setup

    def nothing() -> None:
        return None

    Cands = dict[str, tuple[Callable[[], None], Callable[[int], object]]]
    timings: dict[str, Any] = {}
    for size in args.batches:
        xs = batches(crops_np, size)
        cands: Cands = {}
        for lv in levels:
            cands[f"native@{lv}"] = (level(lv), lambda i, xs=xs: mesh_backend.attention_mesh(xs[i % len(xs)]))
        cands["executorch"] = (nothing, lambda i, xs=xs: et_mesh_np(xs[i % len(xs)]))
        timings[f"attention_mesh batch {size}"] = _interleaved(cands, args.rounds, args.calls, size)
    ds = batches(dets_np, 1)
    cands = {}
    for lv in levels:
        for path in face_paths:
            cands[f"{path}@{lv}"] = (level(lv, path), lambda i: face_backend.detector_batch(ds[i % len(ds)]))
    cands["torch"] = (level(levels[0], "torch"), lambda i: face_backend.detector_batch(ds[i % len(ds)]))
    cands["executorch"] = (nothing, lambda i: et_face_np(ds[i % len(ds)]))
    timings["blazeface batch 1"] = _interleaved(cands, args.rounds, args.calls, 1)

    import executorch.version

    return {
        "cpu": native.cpuinfo_field("model name"),
        "levels": levels,
        "core": args.core,
        "load_average": os.getloadavg(),
        "torch": torch.__version__,
        "executorch": executorch.version.__version__,
        "real_inputs": int(n_real),
        "clip": str(Path(args.clip).name),
        "programs": {
            "attention_mesh": {
                "file": str(mesh_path),
                "build_s": built["attention_mesh"],
                "xnnpack_partitions": _delegates(mesh_path),
                "bytes": mesh_path.stat().st_size,
            },
            "blazeface_short": {
                "file": str(face_path),
                "build_s": built["blazeface_short"],
                "xnnpack_partitions": _delegates(face_path),
                "bytes": face_path.stat().st_size,
            },
        },
        "accuracy_max_abs": accuracy,
        "timings": timings,
    }


# ------------------------------------------------------------------------------------------------------ main


def _print(report: dict[str, Any]) -> None:
    print(
        f"CPU {report['cpu']}, core {report['core']}, one thread; torch {report['torch']}, ExecuTorch "
        f"{report['executorch']}; {report['real_inputs']} real inputs from {report['clip']}; load average "
        + " ".join(f"{x:.1f}" for x in report["load_average"])
    )
    for name, prog in report["programs"].items():
        built = "cached" if prog["build_s"] is None else f"built in {prog['build_s']:.0f} s"
        print(f"program {name}: {prog['xnnpack_partitions']} XNNPACK partitions, {prog['bytes'] / 1e6:.1f} MB, {built}")
    print("accuracy, max abs difference to the eager module on torch's operators (outputs in order):")
    for name, diffs in report["accuracy_max_abs"].items():
        print(f"  {name:36s} " + " ".join(f"{d:.2e}" for d in diffs))
    for what, cands in report["timings"].items():
        et = cands["executorch"]["median_ms"]
        print(
            f"{what}: ms per sample, thread CPU time, median of {len(cands['executorch']['rounds_ms'])} "
            "interleaved rounds (x ExecuTorch; process CPU ms)"
        )
        for name, t in cands.items():
            print(
                f"  {name:20s} {t['median_ms']:7.3f}  ({t['median_ms'] / et:5.2f}x; min {t['min_ms']:.3f}; "
                f"process {t['process_median_ms']:.3f})"
            )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.bench_executorch",
        description="ExecuTorch + XNNPACK (a benchmark-only venv) against our native operators: the attention mesh "
        "and BlazeFace exported from the project's weights, checked against the eager modules on real crops, timed "
        "interleaved on one core and one thread.",
    )
    parser.add_argument("--install", action="store_true", help=f"create {ET_VENV.relative_to(ROOT)} if missing")
    parser.add_argument("--clip", default=str(CLIP), help="video the real inputs come from (default: %(default)s)")
    parser.add_argument("--frames", type=int, default=32, help="real inputs taken from the clip (default 32)")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds (default 7)")
    parser.add_argument("--calls", type=int, default=8, help="timed calls per candidate and round (default 8)")
    parser.add_argument("--batches", default="1,8", help="attention-mesh batch sizes, comma-separated (default 1,8)")
    parser.add_argument("--core", type=int, default=1, help="CPU the worker is pinned to (default 1)")
    parser.add_argument(
        "--levels", default="", help="native levels, comma-separated (default: every level this CPU runs)"
    )
    parser.add_argument("--rebuild", action="store_true", help="re-export the .pte programs even when cached")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(list(argv) if argv is not None else [])  # `python -m bench` calls main()
    try:
        args.batches = [int(b) for b in str(args.batches).split(",") if b]
    except ValueError:
        parser.error(f"--batches must be integers, got {args.batches!r}")
    if not args.batches or not all(1 <= b < MAX_BATCH for b in args.batches):
        parser.error(f"--batches must lie in 1..{MAX_BATCH - 1}")
    if args.frames < max(args.batches) or args.rounds < 1 or args.calls < 1:
        parser.error("--frames must cover the largest batch; --rounds and --calls at least 1")
    if args.core not in os.sched_getaffinity(0):
        parser.error(f"--core {args.core} is not one of this process's CPUs {sorted(os.sched_getaffinity(0))}")
    if not Path(args.clip).is_file():
        parser.error(f"--clip {args.clip}: no such file")
    args.levels = [lv for lv in str(args.levels).split(",") if lv]
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    python = ensure_venv(args.install)
    if python is None:
        print(f"bench executorch: skipped (no ExecuTorch {EXECUTORCH_VERSION} venv at {ET_VENV}; run with --install)")
        return 0
    cmd = [str(python), "-m", "bench.bench_executorch", "--worker", *(argv or [])]
    cmd = [c for c in cmd if c != "--install"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("HMVFAS_ISA", None)  # the worker switches levels itself
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=ROOT, env=env)
    if proc.returncode != 0:
        print(proc.stderr[-4000:], file=sys.stderr)
        print(f"bench executorch: error: the worker failed (exit {proc.returncode})", file=sys.stderr)
        return 1
    report: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(RESULTS, json.dumps(report, indent=1) + "\n")
    _print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
