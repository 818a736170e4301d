"""CLI (through bridge.cli.main), CSV inputs (incl. a dms frames.csv) and configuration errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from bridge.cli import main
from control.config import load_config
from control.csvio import read_reaction_trace
from control.errors import ControlError
from control.lead import eq62_lead
from control.metrics import JSON_KEYS
from control.scenarios import build_scenarios
from control.simulate import run_with_metrics

ISSUE_KEYS = {
    "scenario",
    "controller",
    "reaction_time_s",
    "collision",
    "collision_time_s",
    "min_gap_m",
    "max_abs_e1_m",
    "settled_abs_e1_m",
    "max_abs_accel_error_mps2",
    "accel_error_excl_3s_mps2",
    "rms_jerk_mps3",
    "stabilisation_time_e1_s",
    "stabilisation_time_accel_s",
    "final_adaptive_gains",
}


def _err(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"hmvfas {argv[0]}: error: ")
    return lines[0]


def test_simulate_json_keys_and_values(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["simulate", "--reaction-time", "1.2", "2.0", "--controller", "driver,a-ftsmc", "--json"]) == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert len(data) == 4 and set(JSON_KEYS) == ISSUE_KEYS
    for obj in data:
        assert set(obj) == ISSUE_KEYS
        assert isinstance(obj["stabilisation_time_e1_s"], list) and len(obj["stabilisation_time_e1_s"]) == 4
    drv2 = next(o for o in data if o["controller"] == "driver" and o["reaction_time_s"] == 2.0)
    assert drv2["collision"] is True and drv2["collision_time_s"] == pytest.approx(27.43)
    assert drv2["settled_abs_e1_m"] is None and drv2["final_adaptive_gains"] is None
    af = next(o for o in data if o["controller"] == "a-ftsmc" and o["reaction_time_s"] == 1.2)
    assert af["collision"] is False and len(af["final_adaptive_gains"]) == 3


def test_simulate_table_and_out_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    rc = main(
        ["simulate", "--scenario", "eq62", "--reaction-time", "1.2", "--controller", "driver,a-ftsmc"]
        + ["--out", str(out)]
    )
    assert rc == 0
    text = capsys.readouterr().out
    for name in ("driver", "a-ftsmc"):
        assert f" {name} " in text
    png = (out / "eq62_R1.2.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    trace = np.genfromtxt(out / "eq62_R1.2_a-ftsmc.csv", delimiter=",", names=True)
    names = set(trace.dtype.names or ())
    assert trace.shape[0] == 10001 and {"gap_m", "eta", "xi0", "failsafe"} <= names
    assert {"sim_time_s", "a_machine_mps2", "a_applied_mps2", "speed_mps", "lead_speed_mps"} <= names
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["runs"]) == 2 and (out / "table.txt").exists()
    assert summary["provenance"]["command"] == "simulate" and summary["provenance"]["config"]["sim"]["dt_s"] > 0
    assert not list(out.glob(".*tmp"))  # no temp files left behind


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["simulate", "--scenario", "moon"], "unknown scenario"),
        (["simulate", "--controller", "mpc"], "unknown controller 'mpc'"),
        (["simulate", "--reaction-time", "-0.5"], "--reaction-time"),
        (["simulate", "--reaction-time", "nan"], "--reaction-time"),
        (["simulate", "--set", "pid.kq=1"], "unknown key pid.kq"),
        (["simulate", "--set", "allocation.k1=0.6"], "allocation.k1"),
        (["simulate", "--set", "sim.dt_s=-0.01"], "sim.dt_s"),
        (["simulate", "--set", "pid.kp=nan"], "pid.kp"),
        (["simulate", "--scenario", "sudden", "--reaction-time", "1.0"], "sudden"),
        (["sweep", "--controller", "nope"], "unknown controller"),
    ],
)
def test_bad_input_one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], needle: str) -> None:
    assert needle in _err(capsys, argv)


def test_config_file_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad_key = tmp_path / "a.toml"
    bad_key.write_text("[ftsmc]\nbeta = 1.5\ngamma = 2\n")
    assert "ftsmc.gamma" in _err(capsys, ["simulate", "--config", str(bad_key)])
    nan = tmp_path / "b.toml"
    nan.write_text("[vehicle]\ntau_s = nan\n")
    assert "vehicle.tau_s" in _err(capsys, ["simulate", "--config", str(nan)])
    broken = tmp_path / "c.toml"
    broken.write_text("[pid\nkp = 1\n")
    assert "invalid TOML" in _err(capsys, ["simulate", "--config", str(broken)])
    wrong = tmp_path / "d.toml"
    wrong.write_text('[aftsmc]\nrate = [0.5, 0.05]\nism_layer = "yes"\n')
    assert "aftsmc.rate" in _err(capsys, ["simulate", "--config", str(wrong)])
    good = tmp_path / "e.toml"
    good.write_text("[pid]\nkp = 0.9\n[aftsmc]\nism_layer = false\n")
    cfg = load_config(good)
    assert cfg.pid.kp == 0.9 and cfg.aftsmc.ism_layer is False


def _frames_csv(path: Path, gap: tuple[int, int]) -> None:
    """A frames.csv as the dms pipeline writes it: timestamps at 25 fps, empty R while the face was lost."""
    lines = ["frame,timestamp_s,face_found,reaction_time_s,confidence"]
    for i in range(2501):  # 100 s at 25 fps
        t = 12.0 + i * 0.04  # the video clock need not start at 0
        r = "" if gap[0] <= i < gap[1] else ("nan" if i == gap[1] else "1.2")
        lines.append(f"{i},{t:.2f},{int(r != '')},{r},0.9")
    path.write_text("\n".join(lines) + "\n")


def test_reaction_trace_from_dms_frames_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = tmp_path / "frames.csv"
    _frames_csv(frames, (750, 875))  # unknown from 30 s to 35 s
    trace = read_reaction_trace(frames)
    assert trace.t_s[0] == 0.0 and math.isnan(trace.r_s[750]) and trace.r_s[0] == 1.2
    cfg = load_config()
    (sc,) = build_scenarios("eq62", cfg, reaction_trace=frames)
    assert sc.warning is None  # 2501 rows at 25 fps cover [0, 100.04) s
    tr, m = run_with_metrics(sc, "a-ftsmc", cfg)
    assert np.all(tr.failsafe[3000:3501]) and not tr.failsafe[2999] and not tr.failsafe[3504]
    assert np.all(tr["eta"][3000:3501] == 1.0) and np.all(tr["r_driver_s"][3000:3501] == 2.0)
    assert tr["eta"][100] == pytest.approx(0.768525, abs=1e-6)
    assert not m.collision
    assert main(["simulate", "--reaction-trace", str(frames), "--controller", "a-ftsmc", "--json"]) == 0
    (obj,) = json.loads(capsys.readouterr().out)
    assert obj["reaction_time_s"] is None and obj["collision"] is False


def test_malformed_csv_reports_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "r.csv"
    bad.write_text("t_s,reaction_time_s\n0,1.0\n0.5,1.1\n1.0,abc\n")
    assert ":4:" in _err(capsys, ["simulate", "--reaction-trace", str(bad)])
    bad.write_text("t_s,reaction_time_s\n0,1.0\n0.5\n")
    assert ":3:" in _err(capsys, ["simulate", "--reaction-trace", str(bad)])
    bad.write_text("t_s,reaction_time_s\n0,1.0\n0.5,-1\n")
    assert ":3:" in _err(capsys, ["simulate", "--reaction-trace", str(bad)])
    bad.write_text("t_s,reaction_time_s\n1,1.0\n0.5,1\n")
    assert ":3:" in _err(capsys, ["simulate", "--reaction-trace", str(bad)])
    bad.write_text("when,reaction_time_s\n1,1.0\n")
    assert "time column" in _err(capsys, ["simulate", "--reaction-trace", str(bad)])
    with pytest.raises(ControlError, match="not found"):
        read_reaction_trace(tmp_path / "missing.csv")


def test_lead_profile_csv_roundtrip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lead = eq62_lead()
    path = tmp_path / "lead.csv"
    rows = [f"{k * 0.01:.2f},{v!r}" for k, v in enumerate(lead.v_mps[: lead.n_steps].tolist())]
    path.write_text("t_s,lead_speed_mps\n" + "\n".join(rows) + "\n")
    assert (
        main(
            [
                "simulate",
                "--scenario",
                str(path),
                "--reaction-time",
                "1.2",
                "--controller",
                "a-ftsmc",
                "--json",
            ]
        )
        == 0
    )
    (from_csv,) = json.loads(capsys.readouterr().out)
    assert main(["simulate", "--reaction-time", "1.2", "--controller", "a-ftsmc", "--json"]) == 0
    (ref,) = json.loads(capsys.readouterr().out)
    # the CSV ends one sample earlier (100 s has no "next" speed), otherwise the same run
    assert from_csv["max_abs_e1_m"] == pytest.approx(ref["max_abs_e1_m"], abs=1e-9)
    assert from_csv["min_gap_m"] == pytest.approx(ref["min_gap_m"], abs=1e-9)
    assert from_csv["stabilisation_time_e1_s"] == ref["stabilisation_time_e1_s"]


def test_sweep_cli(capsys: pytest.CaptureFixture[str]) -> None:
    argv = [
        "sweep",
        "--controller",
        "driver",
        "--r-min",
        "1.3",
        "--r-max",
        "1.45",
        "--coarse",
        "4",
        "--points",
        "3",
        "--tol",
        "0.01",
        "--json",
    ]
    assert main(argv) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["controller"] == "driver" and 1.35 <= row["r_star_s"] <= 1.40
    table = [
        "sweep",
        "--controller",
        "driver",
        "--r-min",
        "1.0",
        "--r-max",
        "2.0",
        "--coarse",
        "2",
        "--points",
        "1",
        "--tol",
        "0.5",
    ]
    assert main(table) == 0
    out = capsys.readouterr().out
    assert "R* [s]" in out and "(1.0000, 1.5000]" in out


def test_reaction_trace_from_frames_csv_written_by_dms_records(tmp_path: Path) -> None:
    """Rows made by dms.records.FrameRecord.to_row (the frames.csv writer's cells) replay in control."""
    import csv
    import dataclasses

    from dms.records import COLUMNS, FrameRecord

    def record(i: int, r: float | None) -> FrameRecord:
        values: dict[str, object] = {}
        for f in dataclasses.fields(FrameRecord):
            kind = str(f.type)
            values[f.name] = (
                None
                if "None" in kind
                else False
                if kind == "bool"
                else 0
                if kind == "int"
                else ""
                if kind == "str"
                else 0.0
            )
        values.update(
            frame_index=i,
            timestamp_s=3.0 + i / 30.0,
            reaction_time_s=r,
            unknown_reason=None if r is not None else "no face, reason with a comma",
        )
        return FrameRecord(**values)  # type: ignore[arg-type]

    path = tmp_path / "frames.csv"
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(COLUMNS), lineterminator="\n")
        writer.writeheader()
        for i in range(300):
            writer.writerow(record(i, None if 90 <= i < 150 else 0.8 + i / 1000).to_row())
    trace = read_reaction_trace(path)
    assert trace.t_s[0] == 0.0 and trace.t_s[-1] == pytest.approx(299 / 30.0, abs=1e-6)
    assert np.all(np.isnan(trace.r_s[90:150])) and trace.r_s[10] == pytest.approx(0.81)
    cfg = load_config()
    (sc,) = build_scenarios("eq62", cfg, reaction_trace=path)
    tr, _ = run_with_metrics(sc, "a-ftsmc", cfg)
    assert np.all(tr.failsafe[300:500]) and not tr.failsafe[299] and not tr.failsafe[500]
    # the last row (t = 299/30 s, R = 1.099) holds for one frame period; past t = 10 s R is unknown
    assert tr["eta"][999] == pytest.approx(0.5 * (1 + math.tanh(3 * (1.099 - 1.0))), abs=1e-9)
    assert np.all(tr.failsafe[1000:]) and np.all(tr["eta"][1000:] == 1.0)
    assert sc.warning is not None and "covers 10.00 s, the scenario runs to t = 100.00 s" in sc.warning


def test_print_config_applies_config_and_set(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import tomllib

    f = tmp_path / "c.toml"
    f.write_text("[pid]\nkp = 0.9\n")
    assert main(["sweep", "--config", str(f), "--set", "allocation.k2=4", "--print-config"]) == 0
    text = capsys.readouterr().out
    data = tomllib.loads(text)
    assert data["pid"]["kp"] == 0.9 and data["allocation"]["k2"] == 4.0 and data["idm"]["s0_m"] == 3.0
    f.write_text(text)
    assert load_config(f) == load_config(overrides={"pid": {"kp": 0.9}, "allocation": {"k2": 4.0}})
