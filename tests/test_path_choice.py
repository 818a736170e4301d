"""The face networks' path choice (models/path_choice.py): the decision on hand-made timings, the timing loop on
a fake clock, the cache (hit, stale key, corrupt file), the configuration grammar of ``face.native_kernels`` and
the backends actually switched to the chosen path."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from models import path_choice as pc
from models.path_choice import BLOCKS, NATIVE, TORCH, Candidate, NetworkPaths

V4, V3 = "x86-64-v4", "x86-64-v3"


def c(label: str) -> Candidate:
    return Candidate.parse(label)


# ------------------------------------------------------------------------------------------------ decide


def test_candidate_labels_round_trip_and_bad_labels_are_refused():
    for label in ("native@x86-64-v4", "blocks@x86-64-v3", "torch"):
        assert c(label).label == label
    assert c("native@x86-64-v4") == Candidate(NATIVE, V4)
    for bad in ("native", "torch@x86-64-v4", "onnx", "blocks@"):
        with pytest.raises(ValueError):
            c(bad)


def test_avx512_machine_keeps_the_native_operator():
    """The tuned machine (README): native 1.42 ms, eager + native blocks 3.1, torch's operators 7.7."""
    timings = {
        "attention_mesh": {c("native@x86-64-v4"): 1.42, c("blocks@x86-64-v4"): 3.1, c("torch"): 7.7},
        "blazeface_short": {c("blocks@x86-64-v4"): 0.9, c("torch"): 1.6},
    }
    level, choices = pc.decide(timings, [V4])
    assert level == V4
    assert [(x.network, x.candidate) for x in choices] == [
        ("attention_mesh", Candidate(NATIVE, V4)),
        ("blazeface_short", Candidate(BLOCKS, V4)),
    ]
    assert choices[0].reason == "fastest measured: 1.42 ms vs blocks@x86-64-v4 3.10 ms, torch 7.70 ms"
    assert choices[0].timings_ms == {"native@x86-64-v4": 1.42, "blocks@x86-64-v4": 3.1, "torch": 7.7}


def test_avx2_machine_of_the_issue_falls_back_to_the_fastest_alternative():
    """Issue 20's Zen 3: the native operator 26 ms, eager with native blocks 12.2, torch's operators 11.9: the
    default must not be slower than its fallback, so torch wins there."""
    timings = {"attention_mesh": {c("native@x86-64-v3"): 26.0, c("blocks@x86-64-v3"): 12.2, c("torch"): 11.9}}
    level, (mesh,) = pc.decide(timings, [V3])
    assert mesh.candidate == Candidate(TORCH)
    assert mesh.reason.startswith("fastest measured: 11.90 ms vs blocks@x86-64-v3 12.20 ms, native@x86-64-v3 26.00")
    assert level == V3  # the level stays the runnable one; nothing of this network runs on it


def test_one_level_for_the_process_by_the_summed_best_times():
    """v4 is faster for the mesh, v3 for the detector: per level the sum of each network's best candidate
    (torch counts at every level) decides. v4: 2.0 + min(1.5, 1.4) = 3.4; v3: 2.5 + 0.8 = 3.3 -> v3."""
    timings = {
        "attention_mesh": {c("native@x86-64-v4"): 2.0, c("native@x86-64-v3"): 2.5, c("torch"): 9.0},
        "blazeface_short": {c("blocks@x86-64-v4"): 1.5, c("blocks@x86-64-v3"): 0.8, c("torch"): 1.4},
    }
    level, choices = pc.decide(timings, [V4, V3])
    assert level == V3
    assert [x.candidate for x in choices] == [Candidate(NATIVE, V3), Candidate(BLOCKS, V3)]
    assert "x86-64-v3 for the process: summed 3.30 ms vs x86-64-v4 3.40" in choices[0].reason
    # weighting the detector by its share of the frames (1 in 30) turns it round: v4 2.0 + 1.4/30 < v3 2.5 + 0.8/30
    level, choices = pc.decide(timings, [V4, V3], weights={"blazeface_short": 1 / 30})
    assert level == V4
    assert [x.candidate for x in choices] == [Candidate(NATIVE, V4), Candidate(TORCH)]


def test_ties_go_to_the_better_level_and_the_more_native_path():
    timings = {"attention_mesh": {c("native@x86-64-v4"): 2.0, c("native@x86-64-v3"): 2.0, c("torch"): 2.0}}
    level, (mesh,) = pc.decide(timings, [V4, V3])
    assert (level, mesh.candidate) == (V4, Candidate(NATIVE, V4))


def test_failed_candidates_are_never_chosen():
    timings = {"attention_mesh": {c("native@x86-64-v4"): math.inf, c("blocks@x86-64-v4"): math.nan, c("torch"): 9.0}}
    _, (mesh,) = pc.decide(timings, [V4])
    assert mesh.candidate == Candidate(TORCH)
    assert "native@x86-64-v4 failed" in mesh.reason
    with pytest.raises(ValueError, match="every candidate of attention_mesh failed"):
        pc.decide({"attention_mesh": {c("torch"): math.inf}}, [V4])


def test_without_native_levels_only_torch_is_left():
    level, (mesh,) = pc.decide({"attention_mesh": {c("torch"): 7.0}}, [])
    assert (level, mesh.candidate, mesh.reason) == ("", Candidate(TORCH), "fastest measured: 7.00 ms")


def test_forced_paths_take_each_networks_nearest_path():
    nets = {"attention_mesh": PATHS_ALL, "blazeface_short": (BLOCKS, TORCH), "on_cuda": (TORCH,)}
    plan = pc.forced_plan(nets, NATIVE, V3, "face.native_kernels = true", [V4, V3], threads=1)
    assert [x.candidate for x in plan.networks] == [Candidate(NATIVE, V3), Candidate(BLOCKS, V3), Candidate(TORCH)]
    assert plan.isa == V3 and plan.source == "config" and plan.threads == 1
    assert plan.networks[1].reason == "native asked, blocks is this network's nearest"
    plan = pc.forced_plan(nets, TORCH, V3, "face.native_kernels = false")
    assert {x.candidate for x in plan.networks} == {Candidate(TORCH)} and plan.isa == ""
    record = plan.record()
    assert record["chosen_by"] == "config" and record["detail"] == "face.native_kernels = false"
    assert record["networks"]["attention_mesh"] == {
        "path": "torch",
        "isa": None,
        "reason": "forced by configuration",
        "timings_ms": {},
    }


PATHS_ALL = (NATIVE, BLOCKS, TORCH)


# ----------------------------------------------------------------------------------------------- measure


class FakeNet:
    """A network whose each call advances a fake clock by a fixed cost per (level, path)."""

    def __init__(self, name: str, costs_ms: dict[str, float], clock: list[float], paths=PATHS_ALL):
        self.name, self.costs, self.clock = name, costs_ms, clock
        self.level = ""
        self.path = paths[0]
        self.calls: dict[str, int] = {}
        self.paths = paths

    def handle(self, select: Callable[[str], None] | None = None) -> NetworkPaths:
        return NetworkPaths(self.name, self.paths, self.use, self.run, (1, 4, 4, 3))

    def use(self, path: str) -> None:
        self.path = path

    def run(self, x: np.ndarray) -> None:
        assert x.shape == (1, 4, 4, 3) and x.dtype == np.float32 and 0 <= x.min() and x.max() <= 1
        label = Candidate(self.path, self.level if self.path != TORCH else "").label
        self.calls[label] = self.calls.get(label, 0) + 1
        cost = self.costs[label]
        if math.isinf(cost):
            raise RuntimeError("this path is broken")
        self.clock[0] += cost / 1e3


def fake_machine(costs: dict[str, dict[str, float]]) -> tuple[list[FakeNet], Callable[[str], None], list[float]]:
    clock = [0.0]
    nets = [FakeNet(name, cost, clock) for name, cost in costs.items()]

    def select(level: str) -> None:
        for n in nets:
            n.level = level

    return nets, select, clock


COSTS = {
    "attention_mesh": {
        "native@x86-64-v4": 1.5,
        "native@x86-64-v3": 4.0,
        "blocks@x86-64-v4": 3.0,
        "blocks@x86-64-v3": 3.5,
        "torch": 8.0,
    },
    "blazeface_short": {
        "native@x86-64-v4": 0.5,
        "native@x86-64-v3": 0.6,
        "blocks@x86-64-v4": 0.7,
        "blocks@x86-64-v3": 0.9,
        "torch": math.inf,
    },
}


def test_measure_times_every_candidate_at_its_level():
    nets, select, clock = fake_machine(COSTS)
    timings = pc.measure([n.handle() for n in nets], [V4, V3], select, budget_s=0.0, clock=lambda: clock[0])
    for n in nets:
        row = {k.label: v for k, v in timings[n.name].items()}
        assert row.keys() == COSTS[n.name].keys()
        for label, ms in COSTS[n.name].items():
            assert row[label] == pytest.approx(ms, abs=1e-9) if math.isfinite(ms) else math.isinf(row[label])
        # 2 warm-up calls, then per round one untimed and one timed call; budget 0: MIN_ROUNDS rounds
        assert n.calls["blocks@x86-64-v3"] == 2 + 2 * pc.MIN_ROUNDS
    assert nets[1].calls["torch"] == 1  # failed once: never run again


def test_measure_stops_when_the_budget_is_spent():
    nets, select, clock = fake_machine(
        {"attention_mesh": {"native@x86-64-v4": 10.0, "blocks@x86-64-v4": 10.0, "torch": 10.0}}
    )
    # a round costs 3 x (10 + 10) ms = 60 ms: a 0.2 s budget ends after the round that crosses it (4 rounds)
    pc.measure([nets[0].handle()], [V4], select, budget_s=0.2, clock=lambda: clock[0])
    assert nets[0].calls["torch"] == 2 + 2 * 4


def test_choose_applies_the_plan_to_the_backends(tmp_path: Path):
    nets, select, clock = fake_machine(COSTS)
    handles = [n.handle() for n in nets]
    key = {"threads": 1, "build": "b"}
    plan = pc.choose(handles, [V4, V3], select, tmp_path / "paths.json", key, clock=lambda: clock[0])
    assert plan.source == "measured" and plan.isa == V4
    assert [(n.path, n.level) for n in nets] == [(NATIVE, V4), (NATIVE, V4)]
    assert plan.record()["networks"]["blazeface_short"]["timings_ms"]["torch"] is None  # failed: JSON null


def test_choose_weighs_each_network_by_its_calls_per_frame(tmp_path: Path):
    """One level for the process: the detector of a tracking stage runs on few frames, so its faster level must not
    outweigh the mesh's. Mesh v4 1.5 / v3 3.0 ms, detector v4 3.0 / v3 1.0 ms: per frame at calls 1 and 1, v4 4.5
    vs v3 4.0 (v3 wins); at detector calls 0.1, v4 1.5 + 0.3 = 1.8 vs v3 3.0 + 0.1 = 3.1 (v4 wins)."""
    costs = {
        "attention_mesh": {"native@x86-64-v4": 1.5, "native@x86-64-v3": 3.0, "torch": 9.0},
        "blazeface_short": {"blocks@x86-64-v4": 3.0, "blocks@x86-64-v3": 1.0, "torch": 9.0},
    }
    for detector_calls, level in ((1.0, V3), (0.1, V4)):
        nets, select, clock = fake_machine(costs)
        nets[1].paths = (BLOCKS, TORCH)
        nets[0].paths = (NATIVE, TORCH)
        handles = [
            nets[0].handle(),
            dataclasses.replace(nets[1].handle(), calls_per_frame=detector_calls),
        ]
        cache = tmp_path / f"{level}.json"
        plan = pc.choose(handles, [V4, V3], select, cache, {"threads": 1}, clock=lambda c=clock: c[0])
        assert plan.isa == level, detector_calls
        assert [(n.path, n.level) for n in nets] == [(NATIVE, level), (BLOCKS, level)]


# ------------------------------------------------------------------------------------------------- cache


def _timings() -> dict[str, dict[Candidate, float]]:
    return {"attention_mesh": {c("native@x86-64-v4"): 1.5, c("torch"): 8.0}}


def _key(threads: int = 1) -> dict[str, object]:
    cands = {"attention_mesh": [c("native@x86-64-v4"), c("torch")]}
    return pc.cache_key("0123456789abcdef", "2.13.0", threads, cands)


def test_cache_key_names_build_cpu_torch_threads_and_candidates():
    key = _key(3)
    assert key["build"] == "0123456789abcdef" and key["torch"] == "2.13.0" and key["threads"] == 3
    assert key["candidates"] == {"attention_mesh": ["native@x86-64-v4", "torch"]}
    assert isinstance(key["cpu"], str) and key["cpu"] and len(str(key["cpu_flags"])) == 16


def test_cache_hit_and_stale_key(tmp_path: Path):
    path = tmp_path / "native" / "k" / pc.CACHE_NAME
    assert pc.load_cached(path, _key()) is None  # no file yet
    _, chosen = pc.decide(_timings(), [V4])
    pc.store(path, _key(), _timings(), chosen)
    assert pc.load_cached(path, _key()) == _timings()
    assert pc.load_cached(path, _key(threads=2)) is None  # another thread count: stale, not used
    pc.store(path, _key(threads=2), {"attention_mesh": {c("native@x86-64-v4"): 2.5, c("torch"): 5.0}}, chosen)
    doc = json.loads(path.read_text())
    assert doc["version"] == pc.CACHE_VERSION and len(doc["entries"]) == 2  # both kept
    assert doc["entries"][0]["chosen"] == {"attention_mesh": "native@x86-64-v4"}
    assert pc.load_cached(path, _key()) == _timings()
    assert list(tmp_path.rglob(".*.tmp")) == []  # written atomically, nothing left behind


def test_cli_reports_and_forgets_the_face_path_cache(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    from models import native

    path = tmp_path / "native" / native.build_key() / pc.CACHE_NAME
    assert pc.main(["--cache-dir", str(tmp_path)]) == 0
    assert "no face paths timed for this build yet" in capsys.readouterr().out
    timings = {"attention_mesh": {c("torch"): 8.0, c("native@x86-64-v4"): 1.5}}
    _, chosen = pc.decide(timings, [V4])
    pc.store(path, _key(), timings, chosen)
    assert pc.main(["--cache-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "threads=1 attention_mesh: runs native@x86-64-v4 (native@x86-64-v4 1.50 ms, torch 8.00 ms)" in out
    assert pc.main(["--retime", "--cache-dir", str(tmp_path)]) == 0
    assert f"deleted {path}" in capsys.readouterr().out and not path.exists()
    assert pc.main(["--retime", "--cache-dir", str(tmp_path)]) == 0
    assert "no face-path cache" in capsys.readouterr().out
    path.mkdir()  # a folder where the file should be: cannot be deleted as a file, one line says so
    assert pc.main(["--retime", "--cache-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"cannot delete {path}" in err[0]
    path.rmdir()
    path.write_text("{not json")
    assert pc.main(["--cache-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("python -m models.path_choice: error: ") and "is not JSON" in err[0]


@pytest.mark.parametrize(
    "content",
    [
        "{not json",
        json.dumps({"version": 99, "entries": []}),
        json.dumps({"version": 1, "entries": [1]}),
        json.dumps({"version": 1, "entries": [{"key": "KEY", "timings_ms": {"attention_mesh": {"torch": "fast"}}}]}),
    ],
)
def test_corrupt_cache_is_measured_again_with_one_warning(tmp_path: Path, caplog, content: str):
    path = tmp_path / pc.CACHE_NAME
    key = dict(_key())
    path.write_text(content.replace('"KEY"', json.dumps(key)))
    with pytest.raises(pc.CacheError):
        pc.load_cached(path, key)
    nets, select, clock = fake_machine({"attention_mesh": {"native@x86-64-v4": 1.5, "torch": 8.0}})
    nets[0].paths = (NATIVE, TORCH)
    handles = [nets[0].handle()]
    with caplog.at_level(logging.WARNING, logger="hmvfas.models.path_choice"):
        plan = pc.choose(handles, [V4], select, path, key, clock=lambda: clock[0])
    assert plan.source == "measured" and plan.choice("attention_mesh").candidate == Candidate(NATIVE, V4)
    assert len([r for r in caplog.records if "face-path cache is unusable" in r.getMessage()]) == 1
    # rewritten: the next process reads it and times nothing
    runs = dict(nets[0].calls)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="hmvfas.models.path_choice"):
        again = pc.choose(handles, [V4], select, path, key)
    assert again.source == "cache" and again.detail == str(path) and nets[0].calls == runs
    assert again.choice("attention_mesh").timings_ms == pytest.approx({"native@x86-64-v4": 1.5, "torch": 8.0})
    assert caplog.records == []


def test_unwritable_cache_keeps_the_choice_and_warns(tmp_path: Path, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("")
    nets, select, clock = fake_machine(
        {"attention_mesh": {"native@x86-64-v4": 9.0, "blocks@x86-64-v4": 1.0, "torch": 8.0}}
    )
    with caplog.at_level(logging.WARNING, logger="hmvfas.models.path_choice"):
        plan = pc.choose(
            [nets[0].handle()], [V4], select, blocker / "sub" / pc.CACHE_NAME, {"threads": 1}, clock=lambda: clock[0]
        )
    assert plan.choice("attention_mesh").path == BLOCKS and nets[0].path == BLOCKS and plan.detail == ""
    assert any("cannot cache the face-path timings" in r.getMessage() for r in caplog.records)


def test_a_single_path_everywhere_is_not_timed(tmp_path: Path):
    nets, select, clock = fake_machine({"attention_mesh": {"torch": 8.0}})
    nets[0].paths = (TORCH,)
    plan = pc.choose([nets[0].handle()], [], select, tmp_path / pc.CACHE_NAME, {"threads": 1})
    assert plan.source == "only path" and plan.isa == "" and nets[0].calls == {}
    assert not (tmp_path / pc.CACHE_NAME).exists()


# ------------------------------------------------------------------------------- configuration and backends


@pytest.mark.parametrize(
    ("assignment", "value", "forced"),
    [
        (None, "auto", None),
        ("face.native_kernels=true", True, NATIVE),  # the old TOML values keep working
        ("face.native_kernels=false", False, TORCH),
        ("face.native_kernels=blocks", BLOCKS, BLOCKS),
        ("face.native_kernels=native", NATIVE, NATIVE),
        ("face.native_kernels=torch", TORCH, TORCH),
    ],
)
def test_native_kernels_grammar(assignment: str | None, value: bool | str, forced: str | None):
    from dms.config import config_to_toml, load_config

    cfg = load_config(None, [assignment] if assignment else [])
    assert cfg.face.native_kernels == value and cfg.face.forced_path == forced
    text = config_to_toml(cfg)
    assert "native_kernels = " in text and load_config(None, {}).face.native_kernels == "auto"


def test_native_kernels_refuses_other_words():
    from dms.config import load_config
    from dms.errors import DmsError

    with pytest.raises(DmsError, match="face.native_kernels must be one of auto, native, blocks, torch, got 'fast'"):
        load_config(None, ["face.native_kernels=fast"])


def test_attention_backend_paths_switch_the_module_and_agree(native_loaded: None):
    """Each path really runs what it names (the native operator, native blocks, torch's operators) and all three
    give the same landmarks to float rounding (the tolerance of tests/test_attention_native.py)."""
    from models.attention import TorchAttentionBackend
    from models.attention_native import NativeAttentionMesh
    from models.layers import SameConv2d

    att = TorchAttentionBackend("cpu")
    assert att.paths() == (NATIVE, BLOCKS, TORCH) and att.path == NATIVE
    x = pc.synthetic_input((2, 192, 192, 3), (0.0, 1.0))
    out = {}
    for path in (NATIVE, BLOCKS, TORCH):
        att.use_path(path)
        depthwise = [m.native for m in att.module.modules() if isinstance(m, SameConv2d) and m.depthwise]
        assert isinstance(att.net, NativeAttentionMesh) == (path == NATIVE)
        assert depthwise and all(d == (path != TORCH) for d in depthwise)
        out[path] = att.attention_mesh(x)
    for path in (BLOCKS, TORCH):
        np.testing.assert_allclose(out[path][0], out[NATIVE][0], rtol=0, atol=1e-3)
        np.testing.assert_allclose(out[path][1], out[NATIVE][1], rtol=0, atol=1e-4)
    with pytest.raises(ValueError, match="not available"):
        TorchAttentionBackend("cpu", native=False).use_path(NATIVE)


def test_face_stage_forced_by_configuration_records_why(native_loaded: None):
    from dms.face import FaceStage, FaceStageConfig
    from dms.pipeline import face_stage_record

    stage = FaceStage(FaceStageConfig(native_kernels=BLOCKS), device="cpu")
    record = face_stage_record(stage)
    assert record is not None and record["chosen_by"] == "config"
    assert record["detail"] == 'face.native_kernels = "blocks"'
    assert {k: v["path"] for k, v in record["networks"].items()} == {
        "blazeface_short": BLOCKS,
        "attention_mesh": BLOCKS,
    }
    assert stage.pipeline.attention.path == BLOCKS  # type: ignore[attr-defined]
    off = FaceStage(FaceStageConfig(native_kernels=False, landmark_model="facemesh"), device="cpu")
    record = face_stage_record(off)
    assert record is not None and record["isa"] is None
    assert {k: v["path"] for k, v in record["networks"].items()} == {
        "blazeface_short": TORCH,
        "facemesh": TORCH,
        "iris_landmark": TORCH,
    }
    assert face_stage_record(object()) is None  # an injected stage of another kind says nothing


def _fastest_was_chosen(record: dict[str, object]) -> None:
    """Each measured network runs on its fastest timed candidate at the plan's level."""
    networks = record["networks"]
    assert isinstance(networks, dict) and networks
    for name, entry in networks.items():
        fits = {
            k: v
            for k, v in entry["timings_ms"].items()
            if v is not None and ("@" not in k or k.endswith(str(record["isa"])))
        }
        chosen = entry["path"] + (f"@{entry['isa']}" if entry["isa"] else "")
        assert fits[chosen] == min(fits.values()), name


def test_auto_measures_once_then_reads_the_cache(native_loaded: None, tmp_path: Path, monkeypatch):
    from dms.face import FaceStage, FaceStageConfig

    cache = tmp_path / pc.CACHE_NAME
    monkeypatch.setattr(pc, "cache_file", lambda: cache)
    first = FaceStage(FaceStageConfig(), device="cpu")
    record = first.path_record()
    assert record is not None and record["chosen_by"] == "measured" and record["detail"] == str(cache)
    assert record["runnable_isas"] and record["isa"] in record["runnable_isas"]
    assert set(record["networks"]) == {"blazeface_short", "attention_mesh"}
    assert set(record["networks"]["attention_mesh"]["timings_ms"]) == {
        f"{p}@{lv}" for p in (NATIVE, BLOCKS) for lv in record["runnable_isas"]
    } | {TORCH}
    _fastest_was_chosen(record)
    assert first.pipeline.attention.path == record["networks"]["attention_mesh"]["path"]  # type: ignore[attr-defined]
    assert record["measure_s"] > 0
    second = FaceStage(FaceStageConfig(), device="cpu")
    again = second.path_record()
    assert again is not None and again["chosen_by"] == "cache" and again["measure_s"] is None
    assert {k: v["path"] for k, v in again["networks"].items()} == {k: v["path"] for k, v in record["networks"].items()}


def test_dms_verbose_says_which_path_runs_and_summary_records_it(tmp_path: Path):
    import subprocess
    import sys

    from tests.data_paths import SAMPLES

    root = Path(__file__).resolve().parents[1]
    clip = SAMPLES / "id2_vcd_swwp2s.mpg"
    cmd = [sys.executable, "-m", "bridge.cli", "-v", "dms", str(clip), "--out", str(tmp_path), "--device", "cpu"]
    r = subprocess.run([*cmd, "--max-frames", "5"], cwd=root, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    record = summary["face_stage"]
    assert record["chosen_by"] in ("measured", "cache")
    for name, entry in record["networks"].items():
        label = entry["path"] + (f"@{entry['isa']}" if entry["isa"] else "")
        assert f"face stage: {name} on {label} (" in r.stderr
    _fastest_was_chosen(record)


def test_one_thread_is_timed_on_cpu_time_not_wall_time() -> None:
    """With one torch thread every network's work is on the calling thread: its CPU time is the measure, and a
    sleep (what another process's load looks like to this thread) does not count; with more threads wall time."""
    import time

    clock = pc.timing_clock(1)
    t0 = clock()
    time.sleep(0.05)
    assert clock() - t0 < 0.02
    wall = pc.timing_clock(2)
    t0 = wall()
    time.sleep(0.05)
    assert wall() - t0 >= 0.05
