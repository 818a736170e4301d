"""Which way each face network runs on this machine: chosen by measurement, cached with the native build.

A face network can run on up to three paths (``PATHS``):

- ``native``: the whole network as one native operator (the attention mesh, models/attention_native.py; the
  BlazeFace detector, models/blazeface_native.py);
- ``blocks``: the eager torch module with its blocks and bias + activation steps on the native kernels
  (models/native.py);
- ``torch``: the eager torch module on torch's own operators (oneDNN; also the path on CUDA and without a
  compiler).

The two native paths run at an instruction-set level (``x86-64-v4`` = AVX-512, ``x86-64-v3`` = AVX2 + FMA, ...;
one level for the whole process, ``models.native.select_isa``). Which is fastest depends on the CPU: on an AVX-512
Zen 4 the one native operator was the fastest mesh, on an AVX2 Zen 3 the same build ran 2x slower than the eager
module (issue 20). So nothing is assumed: at first use on a machine :func:`measure` times every candidate (path
at each runnable level, ``Candidate``) of each network on fixed synthetic inputs of the network's input shape
(the networks are dense convolutions: their cost does not depend on the pixel values) in interleaved rounds
within a small budget (about a second), :func:`decide` picks the fastest (a pure function: timings in, choice
and reason out), and the timings are cached as JSON beside the native build (``cache_file``), keyed by the build,
the CPU's model name and flags, torch's version and thread count, and the candidates (:func:`cache_key`), so a
later process reads the choice instead of timing again. A corrupt cache file is re-measured and rewritten (one
warning).

:class:`PathPlan` is the outcome (measured, read from the cache, forced by configuration, or the only path
there is) with a reason per network; :meth:`PathPlan.record` is what ``summary.json`` records, and
:meth:`PathPlan.describe` what ``hmvfas -v`` logs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from control.infra.atomic import atomic_write
from models import native
from models.native import native_capable

NATIVE = "native"  # the whole network as one native operator
BLOCKS = "blocks"  # the eager module, blocks on the native kernels
TORCH = "torch"  # the eager module on torch's operators
PATHS = (NATIVE, BLOCKS, TORCH)
ISA_PATHS = frozenset({NATIVE, BLOCKS})  # the paths that run at an instruction-set level
CACHE_VERSION = 1
CACHE_NAME = "face_paths.json"
MAX_CACHE_ENTRIES = 32  # per build: thread counts x network sets; the oldest are dropped
BUDGET_S = 1.0  # measurement time after the warm-up (every candidate still gets MIN_ROUNDS rounds)
MIN_ROUNDS = 3
MAX_ROUNDS = 15

log = logging.getLogger("hmvfas.models.path_choice")


@dataclass(frozen=True, order=True)
class Candidate:
    """One way of running a network: a path, and for the native paths the instruction-set level."""

    path: str
    isa: str = ""  # "" for the torch path

    @property
    def label(self) -> str:
        """``native@x86-64-v4``, ``blocks@x86-64-v3``, ``torch``."""
        return f"{self.path}@{self.isa}" if self.isa else self.path

    @staticmethod
    def parse(label: str) -> Candidate:
        path, _, isa = label.partition("@")
        if path not in PATHS or (path in ISA_PATHS) != bool(isa):
            raise ValueError(f"not a face-network candidate: {label!r}")
        return Candidate(path, isa)


Timings = Mapping[str, Mapping[Candidate, float]]  # network -> candidate -> ms per call (inf: it failed)


@dataclass(frozen=True)
class NetworkChoice:
    """The path one network runs on, and why."""

    network: str
    candidate: Candidate
    reason: str
    timings_ms: Mapping[str, float] = field(default_factory=dict)  # candidate label -> ms per call

    @property
    def path(self) -> str:
        return self.candidate.path


@dataclass(frozen=True)
class PathPlan:
    """The face networks' paths: ``isa`` is the level the native kernels run at ("" when none does); ``source``
    says how the plan came about: "measured", "cache", "config" (forced by ``face.native_kernels``) or
    "only path" (one candidate per network: CUDA, no native build); ``detail`` the cache file, the setting or
    why there is one path only."""

    isa: str
    networks: tuple[NetworkChoice, ...]
    source: str
    detail: str = ""
    runnable_isas: tuple[str, ...] = ()
    threads: int = 0
    measure_s: float | None = None

    def choice(self, network: str) -> NetworkChoice:
        for c in self.networks:
            if c.network == network:
                return c
        raise KeyError(network)

    def record(self) -> dict[str, Any]:
        """The JSON record of the plan (``summary.json`` ``face_stage``)."""
        return {
            "chosen_by": self.source,
            "detail": self.detail,
            "isa": self.isa or None,
            "runnable_isas": list(self.runnable_isas),
            "torch_threads": self.threads,
            "measure_s": self.measure_s,
            "networks": {
                c.network: {
                    "path": c.candidate.path,
                    "isa": c.candidate.isa or None,
                    "reason": c.reason,
                    "timings_ms": {k: (v if math.isfinite(v) else None) for k, v in c.timings_ms.items()},
                }
                for c in self.networks
            },
        }

    def describe(self) -> list[str]:
        """One line per network: ``face stage: attention_mesh on native@x86-64-v4 (measured: ...)``."""
        how = {
            "cache": f"measured earlier, cached in {self.detail}",
            "measured": f"measured now, cached in {self.detail}" if self.detail else "measured now, not cached",
        }.get(self.source, self.detail)
        lines = []
        for c in self.networks:
            tail = f"; {how}" if how else ""
            lines.append(f"face stage: {c.network} on {c.candidate.label} ({c.reason}{tail})")
        return lines


# ------------------------------------------------------------------------------------------------ deciding


def _fmt_ms(ms: float) -> str:
    return f"{ms:.2f} ms" if math.isfinite(ms) else "failed"


def decide(
    timings: Timings, levels: Sequence[str], weights: Mapping[str, float] | None = None
) -> tuple[str, tuple[NetworkChoice, ...]]:
    """The instruction-set level and each network's fastest candidate, from measured ms per call.

    ``levels``: the runnable levels, best first (empty without native kernels). The level is one for the process:
    the one whose networks' best candidates (the torch path counts at every level) sum to the least time per call,
    each network weighted by ``weights`` (default 1: one call of each per frame); ties go to the earlier level
    and, within a network, to the earlier candidate. Failed candidates (inf or NaN) are never chosen; a network
    whose candidates all failed raises ValueError."""
    weights = weights or {}
    usable = {
        net: {c: ms for c, ms in cands.items() if math.isfinite(ms) and ms >= 0.0} for net, cands in timings.items()
    }
    for net, cands in usable.items():
        if not cands:
            raise ValueError(f"every candidate of {net} failed; nothing to choose")

    def best_at(net: str, level: str) -> tuple[Candidate, float] | None:
        fits = [(c, ms) for c, ms in usable[net].items() if c.isa in ("", level)]
        return min(fits, key=lambda item: item[1]) if fits else None

    def cost(level: str) -> float:
        total = 0.0
        for net in usable:
            found = best_at(net, level)
            total += math.inf if found is None else weights.get(net, 1.0) * found[1]
        return total

    options = list(levels) or [""]
    costs = {level: cost(level) for level in options}
    level = min(options, key=lambda lv: costs[lv])  # min keeps the first of equal costs: the best level
    if not math.isfinite(costs[level]):
        raise ValueError("no instruction-set level runs every network")
    level_note = ""
    others = [lv for lv in options if lv != level and lv]
    if level and others:
        level_note = f"; {level} for the process: summed {costs[level]:.2f} ms vs " + ", ".join(
            f"{lv} {costs[lv]:.2f}" for lv in others
        )
    choices = []
    for net, row in timings.items():
        found = best_at(net, level)
        assert found is not None
        chosen, ms = found
        rest = sorted(
            ((c, t) for c, t in row.items() if c != chosen), key=lambda item: (not math.isfinite(item[1]), item[1])
        )
        others_text = ", ".join(f"{c.label} {_fmt_ms(t)}" for c, t in rest)
        reason = f"fastest measured: {_fmt_ms(ms)}" + (f" vs {others_text}" if others_text else "") + level_note
        labels = {c.label: t for c, t in row.items()}
        choices.append(NetworkChoice(net, chosen, reason, labels))
    return level, tuple(choices)


def forced_plan(
    networks: Mapping[str, Sequence[str]],
    path: str,
    isa: str,
    setting: str,
    levels: Sequence[str] = (),
    threads: int = 0,
) -> PathPlan:
    """The plan when configuration names the path: each network on ``path`` where it has it (``native`` falls back
    to ``blocks`` for a network without a single-operator form), else on its first (most native) path that is not
    more native than asked; ``networks``: network -> its available paths, most native first."""
    rank = {p: i for i, p in enumerate(PATHS)}
    choices = []
    for net, paths in networks.items():
        fitting = [p for p in paths if rank[p] >= rank[path]]
        chosen = fitting[0] if fitting else paths[-1]
        cand = Candidate(chosen, isa if chosen in ISA_PATHS else "")
        why = "forced by configuration" if chosen == path else f"{path} asked, {chosen} is this network's nearest"
        choices.append(NetworkChoice(net, cand, why))
    used_isa = isa if any(c.candidate.isa for c in choices) else ""
    return PathPlan(used_isa, tuple(choices), "config", setting, tuple(levels), threads)


# ----------------------------------------------------------------------------------------------- measuring


@dataclass(frozen=True)
class NetworkPaths:
    """One network of the face stage as the measurement sees it: the paths its backend can run (most native
    first), how to switch the backend to one, and how to run it once on a (N, H, W, 3) float32 input."""

    network: str
    paths: tuple[str, ...]
    use: Callable[[str], None]
    run: Callable[[np.ndarray], object]
    input_shape: tuple[int, int, int, int]
    value_range: tuple[float, float] = (0.0, 1.0)
    # how often the network runs per frame: its weight when one level is chosen for the process (the detector
    # of a tracking face stage runs only when the track is lost, dms.face.TRACKING_DETECTOR_CALLS)
    calls_per_frame: float = 1.0

    def candidates(self, levels: Sequence[str]) -> list[Candidate]:
        out: list[Candidate] = []
        for path in self.paths:
            if path in ISA_PATHS:
                out.extend(Candidate(path, level) for level in levels)
            else:
                out.append(Candidate(path))
        return out


def synthetic_input(shape: tuple[int, int, int, int], value_range: tuple[float, float]) -> np.ndarray:
    """A fixed pseudo-random input (seed 0) of the network's shape and value range."""
    lo, hi = value_range
    rng = np.random.default_rng(0)
    return (lo + (hi - lo) * rng.random(shape)).astype(np.float32)


def timing_clock(threads: int) -> Callable[[], float]:
    """The clock the paths are timed with: the calling thread's CPU time when the networks run on one torch
    thread (their work is then all on this thread, and CPU time is what other processes on a loaded machine
    disturb least: a choice cached from a busy minute stays right), wall time with more threads (their
    workers' time is not the caller's)."""
    return time.thread_time if threads == 1 else time.perf_counter


def measure(
    nets: Sequence[NetworkPaths],
    levels: Sequence[str],
    select_isa: Callable[[str], None],
    budget_s: float = BUDGET_S,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, dict[Candidate, float]]:
    """Median ms per call of every candidate of every network: two untimed warm-up calls each, then interleaved
    rounds (each round switches to each candidate, runs it once untimed, then times it) until ``budget_s`` is
    spent and at least ``MIN_ROUNDS`` are done (at most ``MAX_ROUNDS``). A candidate that raises is timed as inf
    (never chosen) and logged at debug level. The last candidate's path stays selected: apply the choice after."""
    plan = [(n, c, synthetic_input(n.input_shape, n.value_range)) for n in nets for c in n.candidates(levels)]
    samples: dict[tuple[str, Candidate], list[float]] = {(n.network, c): [] for n, c, _ in plan}
    failed: set[tuple[str, Candidate]] = set()

    def switch(n: NetworkPaths, c: Candidate) -> None:
        if c.isa:
            select_isa(c.isa)
        n.use(c.path)

    def attempt(n: NetworkPaths, c: Candidate, x: np.ndarray, timed: bool) -> None:
        key = (n.network, c)
        if key in failed:
            return
        try:
            switch(n, c)
            n.run(x)
            if timed:
                t0 = clock()
                n.run(x)
                samples[key].append(1e3 * (clock() - t0))
            else:
                n.run(x)
        except Exception as exc:  # any failure of one path rules it out; the others still run
            failed.add(key)
            log.debug("%s on %s failed while timing: %s", n.network, c.label, str(exc).splitlines()[:1])

    for n, c, x in plan:
        attempt(n, c, x, timed=False)
    start = clock()
    rounds = 0
    while rounds < MAX_ROUNDS and (rounds < MIN_ROUNDS or clock() - start < budget_s):
        for n, c, x in plan:
            attempt(n, c, x, timed=True)
        rounds += 1
    out: dict[str, dict[Candidate, float]] = {n.network: {} for n in nets}
    for (net, c), xs in samples.items():
        out[net][c] = statistics.median(xs) if xs and (net, c) not in failed else math.inf
    return out


# ------------------------------------------------------------------------------------------------- caching


def cpu_identity() -> tuple[str, str]:
    """(CPU model name, 16 hex digits of the sorted feature flags) of this machine (/proc/cpuinfo, else
    ``platform.processor()`` and no flags)."""
    model = native.cpuinfo_field("model name") or platform.processor() or platform.machine()
    flags = " ".join(sorted(native.cpuinfo_field("flags").split()))
    return model, hashlib.sha256(flags.encode()).hexdigest()[:16]


def cache_key(
    build: str, torch_version: str, threads: int, candidates: Mapping[str, Sequence[Candidate]]
) -> dict[str, Any]:
    """What a cached measurement is valid for: the native build, this CPU (model and flags), torch's version,
    its thread count and the candidates timed per network."""
    model, flags = cpu_identity()
    return {
        "build": build,
        "cpu": model,
        "cpu_flags": flags,
        "torch": torch_version,
        "threads": int(threads),
        "candidates": {net: [c.label for c in cands] for net, cands in sorted(candidates.items())},
    }


class CacheError(ValueError):
    """The cache file exists but cannot be used (not JSON, or not this format)."""


def _read_entries(path: Path) -> list[dict[str, Any]]:
    """The cache file's entries ([] when it does not exist); CacheError when it is corrupt."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError) as exc:
        raise CacheError(f"cannot read {path}: {exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CacheError(f"{path} is not JSON ({exc.msg} at line {exc.lineno})") from exc
    if not isinstance(data, dict) or data.get("version") != CACHE_VERSION or not isinstance(data.get("entries"), list):
        raise CacheError(f"{path} is not a version {CACHE_VERSION} face-path cache")
    entries: list[dict[str, Any]] = data["entries"]
    if not all(isinstance(e, dict) and isinstance(e.get("key"), dict) for e in entries):
        raise CacheError(f"{path} has malformed entries")
    return entries


def _timings_of(entry: Mapping[str, Any], key: Mapping[str, Any]) -> dict[str, dict[Candidate, float]]:
    raw = entry.get("timings_ms")
    if not isinstance(raw, dict):
        raise CacheError("an entry without timings")
    out: dict[str, dict[Candidate, float]] = {}
    for net, labels in key["candidates"].items():
        row = raw.get(net)
        if not isinstance(row, dict) or set(row) != set(labels):
            raise CacheError(f"the entry's timings of {net} do not match its key")
        values = {}
        for label, ms in row.items():
            if ms is not None and (isinstance(ms, bool) or not isinstance(ms, int | float)):
                raise CacheError(f"timing {net} {label} is not a number")
            values[Candidate.parse(label)] = math.inf if ms is None else float(ms)
        out[net] = values
    return out


def load_cached(path: Path, key: Mapping[str, Any]) -> dict[str, dict[Candidate, float]] | None:
    """The cached timings for ``key`` (None when the file or the entry is missing: another build, CPU, torch,
    thread count or set of candidates); CacheError when the file is corrupt."""
    for entry in _read_entries(path):
        if entry["key"] == dict(key):
            try:
                return _timings_of(entry, key)
            except ValueError as exc:
                raise CacheError(f"{path}: {exc}") from exc
    return None


def store(path: Path, key: Mapping[str, Any], timings: Timings, chosen: Sequence[NetworkChoice]) -> None:
    """Add (or replace) ``key``'s entry, written atomically; the newest ``MAX_CACHE_ENTRIES`` entries are kept
    (a corrupt file is replaced). OSError propagates (the caller logs it: the choice still holds in-process)."""
    try:
        entries = [e for e in _read_entries(path) if e["key"] != dict(key)]
    except CacheError:
        entries = []
    entries.append(
        {
            "key": dict(key),
            "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "timings_ms": {
                net: {c.label: (ms if math.isfinite(ms) else None) for c, ms in cands.items()}
                for net, cands in timings.items()
            },
            "chosen": {c.network: c.candidate.label for c in chosen},
        }
    )
    doc = {"version": CACHE_VERSION, "entries": entries[-MAX_CACHE_ENTRIES:]}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps(doc, indent=1) + "\n")


# ---------------------------------------------------------------------------------------------- the whole


def set_native_layers(model: nn.Module, on: bool) -> None:
    """Every native-capable layer of ``model`` on the native kernels (``on``) or on torch's operators."""

    for m in model.modules():
        if native_capable(m):
            m.native = on  # type: ignore[assignment]


def choose(
    nets: Sequence[NetworkPaths],
    levels: Sequence[str],
    select_isa: Callable[[str], None],
    cache: Path | None,
    key: Mapping[str, Any],
    budget_s: float = BUDGET_S,
    clock: Callable[[], float] | None = None,
) -> PathPlan:
    """Measure (or read from ``cache``) and decide every network's path, then switch the backends to it
    (``select_isa`` the chosen level, ``use`` each network's path). Networks with a single candidate are not
    timed; without any choice to make the plan says "only path"."""
    threads = int(key.get("threads", 0))
    if clock is None:
        clock = timing_clock(threads)
    if all(len(n.candidates(levels)) <= 1 for n in nets):
        only = tuple(
            NetworkChoice(n.network, (n.candidates(levels) or [Candidate(TORCH)])[0], "the only path here")
            for n in nets
        )
        plan = PathPlan(
            levels[0] if levels and any(c.candidate.isa for c in only) else "",
            only,
            "only path",
            runnable_isas=tuple(levels),
            threads=threads,
        )
        apply_plan(plan, nets, select_isa)
        return plan
    timings: dict[str, dict[Candidate, float]] | None = None
    source, detail, spent = "measured", "", None
    if cache is not None:
        try:
            timings = load_cached(cache, key)
        except CacheError as exc:
            log.warning("the face-path cache is unusable (%s); timing the paths again", exc)
        if timings is not None:
            source, detail = "cache", str(cache)
    if timings is None:
        t0 = time.perf_counter()
        timings = measure(nets, levels, select_isa, budget_s, clock)
        spent = time.perf_counter() - t0
    timings = {n.network: timings[n.network] for n in nets}  # the stage's order (the cache's is sorted)
    isa, chosen = decide(timings, levels, {n.network: n.calls_per_frame for n in nets})
    if source == "measured" and cache is not None:
        try:
            store(cache, key, timings, chosen)
            detail = str(cache)
        except OSError as exc:
            log.warning(
                "cannot cache the face-path timings in %s (%s); they are timed again next run",
                cache,
                exc.strerror or exc,
            )
    plan = PathPlan(isa, chosen, source, detail, tuple(levels), threads, spent)
    apply_plan(plan, nets, select_isa)
    return plan


def apply_plan(plan: PathPlan, nets: Sequence[NetworkPaths], select_isa: Callable[[str], None]) -> None:
    """Switch the process to ``plan``'s level and each network's backend to its path."""
    if plan.isa:
        select_isa(plan.isa)
    for n in nets:
        n.use(plan.choice(n.network).path)


# ------------------------------------------------------------------------------------------ this machine


def runnable_levels() -> tuple[str, ...]:
    """The kernel levels of the loaded native library that this CPU runs, best first (``models.native
    .runnable_isas``; () when the library is not loaded); with ``$HMVFAS_ISA`` set only the level it forced."""

    if not native.is_loaded():
        return ()
    if os.environ.get(native.ISA_ENV, "").strip():
        return (native.active_isa(),)
    return native.runnable_isas()


def select_level(level: str) -> None:
    """Run the native kernels at ``level`` from now on (process-wide; ``models.native.select_isa``)."""

    native.select_isa(level)


def active_level() -> str:
    """The level the native kernels run at now ("" when they are not loaded)."""

    return native.active_isa()


def face_paths(nets: Sequence[NetworkPaths], forced: str | None, setting: str = "") -> PathPlan:
    """The face networks' paths on this machine, applied to their backends: ``forced`` (a path name from the
    configuration, ``setting`` its text for the record) or, when None, :func:`choose` with the cache beside the
    native build (``cache_file``)."""
    # lazy: loads torch (start-up time)
    import torch

    levels = runnable_levels()
    threads = torch.get_num_threads()
    if forced is not None:
        plan = forced_plan({n.network: n.paths for n in nets}, forced, active_level(), setting, levels, threads)
        apply_plan(plan, nets, select_level)
        return plan
    candidates = {n.network: n.candidates(levels) for n in nets}
    key = cache_key(native.build_key(), torch.__version__, threads, candidates)
    return choose(nets, levels, select_level, cache_file(), key)


def cache_file() -> Path:
    """``<cache_dir>/native/<build key>/face_paths.json``: beside the native library it was measured with."""

    return native.cache_dir() / "native" / native.build_key() / CACHE_NAME


def cache_report(path: Path) -> list[str]:
    """What ``path`` (a face-path cache) holds, one line per entry and network: when it was timed, the thread
    count, each candidate's median ms (fastest first) and the path chosen. CacheError when it is corrupt."""
    lines: list[str] = []
    for entry in _read_entries(path):
        key = entry["key"]
        when = entry.get("measured_utc", "?")
        chosen = entry.get("chosen", {}) if isinstance(entry.get("chosen"), dict) else {}
        try:
            timings = _timings_of(entry, key)
        except (ValueError, KeyError, AttributeError) as exc:
            raise CacheError(f"{path}: {exc}") from exc
        for net, row in timings.items():
            ranked = sorted(row.items(), key=lambda kv: kv[1])
            times = ", ".join(f"{c.label} {_fmt_ms(ms)}" for c, ms in ranked)
            lines.append(f"{when} threads={key.get('threads', '?')} {net}: runs {chosen.get(net, '?')} ({times})")
    return lines


def forget_cache(path: Path) -> bool:
    """Delete the face-path cache ``path`` so that the next face stage times its paths again; False when there
    was none."""
    try:
        path.unlink()
    except FileNotFoundError:
        return False
    return True


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m models.path_choice``: print this build's face-path cache, or delete it (``--retime``)."""
    parser = argparse.ArgumentParser(
        prog="python -m models.path_choice",
        description="The face networks' paths as measured on this machine (cached beside the native build): which "
        "path each network runs on and every candidate's time per call, fastest first.",
    )
    parser.add_argument(
        "--retime",
        action="store_true",
        help="delete this build's face-path cache, so that the next face stage times every path again (after a "
        "run timed on a loaded machine, say)",
    )
    parser.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help=f"cache root (default {native.cache_dir()}; env HMVFAS_CACHE_DIR)",
    )
    args = parser.parse_args(argv)
    path = (args.cache_dir or native.cache_dir()) / "native" / native.build_key() / CACHE_NAME
    if args.retime:
        try:
            gone = forget_cache(path)
        except OSError as exc:
            print(f"python -m models.path_choice: error: cannot delete {path}: {exc.strerror or exc}", file=sys.stderr)
            return 1
        what = f"deleted {path}" if gone else f"no face-path cache at {path}"
        print(f"{what}; the next face stage times every path again (about a second)")
        return 0
    try:
        lines = cache_report(path)
    except CacheError as exc:
        print(f"python -m models.path_choice: error: {exc}", file=sys.stderr)
        return 1
    if not lines:
        print(f"no face paths timed for this build yet ({path}): the first face stage times them")
        return 0
    try:
        print("\n".join([f"face paths timed on this machine ({path}):", *(f"  {line}" for line in lines)]), flush=True)
    except BrokenPipeError:  # the reader went away (`| head`): stop quietly, as the hmvfas commands do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
