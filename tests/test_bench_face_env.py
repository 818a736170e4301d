"""bench.bench_face's worker environments: an ``HMVFAS_ISA`` ceiling set by the caller reaches the default
face stage's worker (so ``HMVFAS_ISA=x86-64-v3 python -m bench.bench_face`` benches the default as an AVX2 CPU
runs it), and a runtime pinned to a level runs at that level."""

from __future__ import annotations

from bench.bench_face import _runtime_env


def test_the_callers_ceiling_reaches_the_default_worker() -> None:
    env = {"PATH": "/bin", "HMVFAS_ISA": "x86-64-v3"}
    assert _runtime_env("auto", env) == env
    assert _runtime_env("torch", env)["HMVFAS_ISA"] == "x86-64-v3"


def test_a_pinned_runtime_runs_at_its_level() -> None:
    assert _runtime_env("native@x86-64", {"HMVFAS_ISA": "x86-64-v3"})["HMVFAS_ISA"] == "x86-64"
    assert _runtime_env("blocks@x86-64-v4", {})["HMVFAS_ISA"] == "x86-64-v4"
    assert "HMVFAS_ISA" not in _runtime_env("auto", {"PATH": "/bin"})
