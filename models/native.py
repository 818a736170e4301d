"""Native CPU kernels for the face networks: a torch C++ extension (models/csrc/face_ops.cpp) built on this
machine, loaded as the torch operators ``torch.ops.hmvfas.depthwise3x3`` (3x3 depthwise convolution on NHWC
rows), ``torch.ops.hmvfas.bias_prelu_`` (x = PReLU(x + bias) in place, one pass) and the fused residual blocks
``torch.ops.hmvfas.blaze_block`` / ``iris_block`` (a whole block in one dispatch: the networks run eagerly, with
no TorchScript, and these replace the per-operator Python cost that TorchScript used to hide);
``torch.ops.hmvfas.fused_blaze_block`` (a narrow BlazeBlock fused per output row in registers and L1) and
``torch.ops.hmvfas.attention_mesh``, the whole attention mesh in one call from a program packed once from the
eager module (models/attention_native.py).

The 3x3 depthwise convolutions of BlazeFace, FaceMesh and the iris net cost ~35-60 us each through oneDNN on
one core, almost all of it fixed per-call overhead; the native loop does the same sums in ~4-30 us (see
models/layers.py ``SameConv2d``), and each bias + activation becomes one pass instead of two operators. Nothing
changes beyond float rounding (tests/test_models_native.py).

Build: ``python -m models.native`` (``make venv`` runs it), or on first use (``ensure_loaded``; the face
backends pass ``background=True``: the build runs on a thread while they serve on torch's operators): g++ and
ninja compile nine files in parallel (about 55 s of CPU time in all), once per machine, torch version and source.
The library lives in ``cache_dir()`` (``$HMVFAS_CACHE_DIR``, else ``$XDG_CACHE_HOME/hmvfas``, else
``~/.cache/hmvfas``) under ``native/<key>``, where the key hashes every source, torch's version, Python's version,
the compiler flags, the machine and the kernel levels built in. One library carries the kernels of every ISA level
(models/csrc/kernels.h: x86-64-v4 = AVX-512, x86-64-v3 = AVX2 + FMA, and the portable baseline, which is SSE2 on
x86-64 and NEON on aarch64); the library as a whole is compiled for the architecture's baseline (never
``-march=native``) and picks at load the best level this CPU runs (``runnable_isas``), or ``$HMVFAS_ISA``
(which also hides the levels above it, so an AVX-512 machine runs as an AVX2 one would; ``select_isa`` switches
at run time), so it runs well on any CPU it is copied to. Concurrent builds are
serialised by torch's build lock. Without a compiler the networks run on torch's own operators (oneDNN) and say
so once.

Only CPU float32 models use it; CUDA models keep cuDNN's depthwise convolution.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import platform
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from models.layers import SameConv2d

CSRC = Path(__file__).resolve().parent / "csrc"
SOURCE = CSRC / "face_ops.cpp"  # the operators (ATen, threading); the registration and each level's kernels beside it
SOURCES = (
    SOURCE,
    *(CSRC / name for name in ("register.cpp", "kernels_v4.cpp", "kernels_v3.cpp", "kernels_base.cpp")),
    *(CSRC / name for name in ("blazeface.cpp", "detector_v4.cpp", "detector_v3.cpp", "detector_base.cpp")),
    CSRC / "crops.cpp",  # the networks' input crops (models/crops.py)
)
HEADERS = tuple(
    CSRC / name for name in ("ops.h", "simd.h", "kernels.h", "kernels_impl.h", "detector.h", "detector_impl.h")
)
OP_NAMESPACE = "hmvfas"
OP_NAMES: tuple[str, ...] = (
    "depthwise3x3",
    "bias_prelu_",
    "blaze_block",
    "iris_block",
    "attention_mesh",
    "blazeface",
    "affine_crop",
    "runnable_isas",
    "select_isa",
)
ISA_ENV = "HMVFAS_ISA"
# The kernel variants one library carries, best first: on x86-64 AVX-512 (x86-64-v4), AVX2 + FMA (x86-64-v3)
# and the portable baseline; elsewhere the portable one only (named by the machine's baseline level).
X86_KERNEL_LEVELS: tuple[str, ...] = ("x86-64-v4", "x86-64-v3", "x86-64")
# x86-64 micro-architecture levels (the psABI's; GCC >= 11 -march names) by the /proc/cpuinfo flags each needs
# (each level also needs the ones before it).
X86_LEVELS: tuple[tuple[str, frozenset[str]], ...] = (
    ("x86-64-v2", frozenset({"cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3"})),
    ("x86-64-v3", frozenset({"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"})),
    ("x86-64-v4", frozenset({"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"})),
)

log = logging.getLogger("hmvfas.models.native")


@dataclass(frozen=True)
class NativeStatus:
    """Whether the native operators are usable in this process, and why not when they are not."""

    available: bool
    reason: str  # "loaded <path>", "built <path> in N s", or why not (one line)


_LOAD_LOCK = threading.Lock()  # one load per process: a second TORCH_LIBRARY registration of the namespace fails
_FAILED: dict[Path, NativeStatus] = {}  # per process: a library that failed to build or load is not retried
_ENV_KEY = Path(ISA_ENV)  # the _FAILED entry of an invalid $HMVFAS_ISA


def cache_dir() -> Path:
    """Root of this project's machine-local caches (``$HMVFAS_CACHE_DIR`` > ``$XDG_CACHE_HOME/hmvfas`` >
    ``~/.cache/hmvfas``)."""
    explicit = os.environ.get("HMVFAS_CACHE_DIR")
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "hmvfas"


def cpuinfo_field(name: str) -> str:
    """The first value of field ``name`` ("flags", "model name", ...) in /proc/cpuinfo ("" when unreadable or
    absent)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == name:
            return value.strip()
    return ""


def _cpu_flags() -> frozenset[str]:
    """This CPU's feature flags from /proc/cpuinfo (empty when unreadable)."""
    return frozenset(cpuinfo_field("flags").split())


def isa_level(machine: str | None = None, flags: frozenset[str] | None = None) -> str:
    """The highest instruction-set level this CPU's /proc/cpuinfo flags show: the highest ``X86_LEVELS`` entry
    whose flags (and every earlier level's) the CPU has, "x86-64" below v2 (or with unreadable flags);
    "armv8-a" on 64-bit ARM; "" elsewhere (the compiler's default target)."""
    machine = (machine or platform.machine()).lower()
    if machine in ("x86_64", "amd64"):
        have = _cpu_flags() if flags is None else flags
        level = "x86-64"
        for name, needed in X86_LEVELS:
            if not needed <= have:
                break
            level = name
        return level
    if machine in ("aarch64", "arm64"):
        return "armv8-a"
    return ""


def baseline_level(machine: str | None = None) -> str:
    """The level every CPU of this architecture has: what the library as a whole is compiled for."""
    machine = (machine or platform.machine()).lower()
    if machine in ("x86_64", "amd64"):
        return "x86-64"
    return "armv8-a" if machine in ("aarch64", "arm64") else ""


def kernel_levels(machine: str | None = None) -> tuple[str, ...]:
    """The kernel variants a library of this architecture carries, best first."""
    machine = (machine or platform.machine()).lower()
    if machine in ("x86_64", "amd64"):
        return X86_KERNEL_LEVELS
    return (baseline_level(machine) or "generic",)


def compile_flags(level: str | None = None) -> tuple[str, ...]:
    """g++ flags of the build: -O3 and ``-march=<level>``, by default the architecture's baseline (never
    -march=native): the wider levels' kernels are compiled for their own level inside their translation units
    (``#pragma GCC target``) and chosen at load from the CPU's features, so one library runs on every CPU."""
    target = baseline_level() if level is None else level
    return ("-O3", f"-march={target}") if target else ("-O3",)


def build_key() -> str:
    """16 hex digits naming one build: every source's bytes, torch version, Python version, compiler flags,
    the machine and the kernel levels it carries (one build serves every CPU of the architecture)."""
    h = hashlib.sha256()
    for part in (
        *(path.read_bytes() for path in (*SOURCES, *HEADERS)),
        torch.__version__.encode(),
        f"{sys.version_info[0]}.{sys.version_info[1]}".encode(),
        " ".join(compile_flags()).encode(),
        platform.machine().encode(),
        ",".join(kernel_levels()).encode(),
    ):
        h.update(hashlib.sha256(part).digest())
    return h.hexdigest()[:16]


def library_path(root: Path | None = None) -> Path:
    """Where the built library of this machine's key lives."""
    key = build_key()
    return (root or cache_dir()) / "native" / key / f"hmvfas_native_{key}.so"


def is_loaded() -> bool:
    """True when the ``torch.ops.hmvfas`` operators are registered in this process."""
    try:
        namespace = getattr(torch.ops, OP_NAMESPACE)
        for name in OP_NAMES:
            getattr(namespace, name)
    except (AttributeError, RuntimeError):
        return False
    return True


def build(root: Path | None = None) -> Path:
    """Compile the extension into ``library_path(root)`` and load it; raises RuntimeError (one line) on failure."""
    # lazy: loads torch (start-up time)
    from torch.utils import cpp_extension

    target = library_path(root)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        cpp_extension.verify_ninja_availability()
    except RuntimeError as exc:
        raise RuntimeError("ninja is not installed (pip install ninja)") from exc
    try:
        cpp_extension.load(
            name=target.stem,
            sources=[str(path) for path in SOURCES],
            extra_cflags=list(compile_flags()),
            build_directory=str(target.parent),
            is_python_module=False,
            verbose=False,
        )
    except Exception as exc:  # compiler missing or failing: one line, the caller falls back to oneDNN
        lines = str(exc).splitlines()
        detail = next((ln.strip() for ln in lines if "error:" in ln), None)
        detail = detail or next((ln.strip() for ln in lines if "error" in ln.lower()), str(exc).strip())
        raise RuntimeError(f"building {SOURCE.name} failed: {detail[:300]}") from exc
    if not target.exists():
        raise RuntimeError(f"building {SOURCE.name} produced no {target}")
    return target


def ensure_loaded(build_if_missing: bool = True, root: Path | None = None, background: bool = False) -> NativeStatus:
    """Load the native operators into this process (building them first when allowed and not built yet); the
    kernels' level is the best this CPU runs, or ``$HMVFAS_ISA`` when set (``select_isa``).

    ``background``: a missing library is built on a thread (once per process; loaded into the process when
    done, for the models built after it) and this call returns at once, unavailable: the caller serves on
    torch's operators meanwhile. One line says so, another the measured build time (``wait_for_build``)."""
    with _LOAD_LOCK:
        if background and build_if_missing and not is_loaded() and not library_path(root).exists():
            return _start_background_build(root)
        return _ensure_loaded(build_if_missing, root)


_BUILDS: dict[Path, tuple[threading.Thread, list[NativeStatus]]] = {}  # per process: background builds


def _start_background_build(root: Path | None) -> NativeStatus:
    path = library_path(root)
    if path in _FAILED:
        return _FAILED[path]
    waiting = NativeStatus(False, f"being built in the background into {path.parent}; torch's operators meanwhile")
    if path not in _BUILDS:
        log.warning(
            "building the native CPU kernels once for this machine in the background into %s; the face networks "
            "use torch's operators until it is done (python -m models.native builds it ahead)",
            path.parent,
        )
        result: list[NativeStatus] = []

        def run() -> None:
            with _LOAD_LOCK:
                result.append(_ensure_loaded(True, root, announce=False))

        thread = threading.Thread(target=run, name="hmvfas-native-build", daemon=True)
        _BUILDS[path] = (thread, result)
        thread.start()
    return waiting


def wait_for_build(timeout_s: float | None = None, root: Path | None = None) -> NativeStatus | None:
    """The outcome of this process's background build (``ensure_loaded(background=True)``) once it is done
    (waiting up to ``timeout_s``); None when none was started or it is still running."""
    started = _BUILDS.get(library_path(root))
    if started is None:
        return None
    thread, result = started
    thread.join(timeout_s)
    return result[0] if result else None


def _ensure_loaded(build_if_missing: bool, root: Path | None, announce: bool = True) -> NativeStatus:
    if _ENV_KEY in _FAILED:
        return _FAILED[_ENV_KEY]
    if is_loaded():
        return NativeStatus(True, f"already loaded, kernels {active_isa()}")
    path = library_path(root)
    if path in _FAILED:
        return _FAILED[path]
    if path.exists():
        try:
            torch.ops.load_library(str(path))  # type: ignore[no-untyped-call]
            return _with_level(f"loaded {path}")
        except (OSError, RuntimeError) as exc:
            if not build_if_missing:
                return _fail(path, f"cannot load {path}: {str(exc).splitlines()[0]}")
    elif not build_if_missing:
        return NativeStatus(False, f"not built for this machine ({path} missing); run python -m models.native")
    if announce:
        log.warning("building the native CPU kernels once for this machine into %s", path.parent)
    start = time.monotonic()
    try:
        build(root)
    except RuntimeError as exc:
        return _fail(path, str(exc))
    took_s = time.monotonic() - start
    log.warning("built the native CPU kernels in %.1f s into %s", took_s, path.parent)
    return _with_level(f"built {path} in {took_s:.1f} s")


def _with_level(done: str) -> NativeStatus:
    """The status after a load: the level forced by ``$HMVFAS_ISA`` (an invalid one makes the operators
    unavailable in this process, one line says why) or the best this CPU runs."""
    wanted = os.environ.get(ISA_ENV, "").strip()
    if wanted:
        try:
            select_isa(wanted)
        except ValueError as exc:
            return _fail(_ENV_KEY, f"{ISA_ENV}={wanted}: {exc}")
    return NativeStatus(True, f"{done}, kernels {active_isa()}{f' ({ISA_ENV})' if wanted else ''}")


def _fail(key: Path, reason: str) -> NativeStatus:
    """Record a failed build/load (not retried in this process) and say so once, in one line."""
    status = NativeStatus(False, reason)
    _FAILED[key] = status
    log.warning("native CPU kernels unavailable (%s); using torch's operators (slower)", reason)
    return status


def runnable_isas() -> tuple[str, ...]:
    """The kernel levels built into the library that this CPU runs, best first (e.g. ("x86-64-v4",
    "x86-64-v3", "x86-64")): the loaded library's own answer (``__builtin_cpu_supports``), else from the CPU's
    flags; none above ``$HMVFAS_ISA`` when it is set (``select_isa`` refuses them too)."""
    if is_loaded():
        return _capped(tuple(str(torch.ops.hmvfas.runnable_isas()).split(",")))
    levels = kernel_levels()
    if levels != X86_KERNEL_LEVELS:
        return _capped(levels)
    have = isa_level()
    if have == "x86-64-v4":
        return _capped(levels)
    return _capped(levels[1:] if have == "x86-64-v3" else levels[2:])


def _capped(levels: tuple[str, ...]) -> tuple[str, ...]:
    """``levels`` without those above ``$HMVFAS_ISA`` (when it names one of them): a process with
    ``HMVFAS_ISA=x86-64-v3`` on an AVX-512 CPU runs, tests and benches as an AVX2 CPU would."""
    wanted = os.environ.get(ISA_ENV, "").strip()
    return levels[levels.index(wanted) :] if wanted in levels else levels


def active_isa() -> str:
    """The kernel level the native operators use in this process ("" when they are not loaded)."""
    return str(torch.ops.hmvfas.select_isa("")) if is_loaded() else ""


def select_isa(level: str) -> None:
    """Switch the native kernels of this process to ``level`` (one of ``runnable_isas()``); loads the library
    first (building it when missing). ValueError (one line) for a level this library lacks or this CPU cannot
    run; RuntimeError (one line) when the library cannot be built or loaded."""
    runnable = runnable_isas()
    if level not in runnable:
        known = kernel_levels()
        why = "not a level this CPU runs" if level in known else "not a kernel level of this library"
        raise ValueError(f"{level!r} is {why} (this CPU runs {', '.join(runnable)})")
    if not is_loaded():
        status = ensure_loaded(build_if_missing=True)
        if not status.available:
            raise RuntimeError(f"native kernels unavailable: {status.reason}")
    torch.ops.hmvfas.select_isa(level)


def native_capable(module: nn.Module) -> bool:
    """A module with a native form whose float32 parameters are on the CPU: a 3x3 depthwise ``SameConv2d``
    (``depthwise3x3``), or a block, head or network whose bias + activation steps can use ``bias_prelu_``
    (every such module has a boolean ``native`` attribute, off by default)."""

    params = list(module.parameters())
    on_cpu = bool(params) and all(p.device.type == "cpu" and p.dtype == torch.float32 for p in params)
    if not isinstance(getattr(module, "native", None), bool):
        return False
    if not isinstance(module, SameConv2d):
        return on_cpu
    conv = module.conv
    return (
        on_cpu
        and module.depthwise
        and conv.kernel_size == (3, 3)
        and module.stride in (1, 2)
        and module.tf_pad[0] in (0, 1)
        and conv.bias is not None
    )


def enable(model: nn.Module, build_if_missing: bool = True, background: bool = False) -> NativeStatus:
    """Switch every native-capable layer of ``model`` to the native operators (when they load; ``background``:
    a missing library is built on a thread while the model stays on torch's operators, ``ensure_loaded``).

    Returns the load status; on failure the model is unchanged (torch's operators); a failed build or load
    is logged once per process (one line on stderr) and not retried."""
    layers = [m for m in model.modules() if native_capable(m)]
    if not layers:
        return NativeStatus(False, "no CPU layer with a native form")
    status = ensure_loaded(build_if_missing, background=background)
    if not status.available:
        return status
    for m in layers:
        m.native = True  # type: ignore[assignment]
    return status


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m models.native",
        description="Build (or check) the native CPU kernels of the face networks for this machine: a torch C++ "
        "extension compiled with g++ and ninja into the cache directory (every ISA level in one library, chosen at "
        "load; ~55 s of CPU time in parallel files, once per machine, torch version and source).",
    )
    parser.add_argument("--check", action="store_true", help="only report whether a build for this machine exists")
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help=f"cache root (default {cache_dir()}; env HMVFAS_CACHE_DIR)"
    )
    args = parser.parse_args(argv)
    if args.check:
        path = library_path(args.cache_dir)
        print(f"{'built' if path.exists() else 'not built'}: {path}")
        return 0 if path.exists() else 1
    status = ensure_loaded(build_if_missing=True, root=args.cache_dir)
    if not status.available:
        print(f"python -m models.native: error: {status.reason}", file=sys.stderr)
        return 1
    print(f"native kernels: {status.reason}; levels this CPU runs: {', '.join(runnable_isas())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
