"""Outputs are checked before the work starts: an existing file where a folder is wanted (or a file where a
parent folder should be) is one line on stderr and exit 2 for every command that writes a folder, before it
reads a frame or runs a step."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from control.infra.outputs import output_dir_problem

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "bbaf2n.mpg"


def test_output_dir_problem(tmp_path: Path) -> None:
    f = tmp_path / "f"
    f.write_text("x")
    assert output_dir_problem(tmp_path / "new" / "deeper") is None
    assert output_dir_problem(tmp_path) is None
    assert output_dir_problem(f) == f"output folder {f} exists and is not a folder"
    assert output_dir_problem(f / "sub") == f"cannot create output folder {f / 'sub'}: {f} is a file"


@pytest.mark.parametrize(
    "argv",
    [
        ["control", "--duration", "1"],
        ["control", "--reaction-trace", "TRACE", "--duration", "1"],
        ["simulate", "--controller", "pid"],
        ["dms", str(CLIP)],
        ["vision", str(CLIP)],
        ["run", str(CLIP), "--duration", "1"],
    ],
    ids=["control", "control-replay", "simulate", "dms", "vision", "run"],
)
@pytest.mark.parametrize("where", ["file", "below-file"])
def test_existing_file_as_out_is_one_line_exit_2(tmp_path: Path, argv: list[str], where: str) -> None:
    blocker = tmp_path / "taken"
    blocker.write_text("keep me\n")
    trace = tmp_path / "r.csv"
    trace.write_text("t_s,reaction_time_s\n0,1.0\n0.5,1.0\n")
    out = blocker if where == "file" else blocker / "sub"
    args = [str(trace) if a == "TRACE" else a for a in argv]
    p = subprocess.run(
        [sys.executable, "-m", "bridge.cli", *args, "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr[-2000:]
    err = p.stderr.strip()
    assert err.count("\n") == 0 and err.startswith(f"hmvfas {argv[0]}: error: "), err
    assert str(blocker) in err
    assert blocker.read_text() == "keep me\n" and sorted(x.name for x in tmp_path.iterdir()) == ["r.csv", "taken"]
    assert p.stdout == ""  # nothing ran (no table, no progress)


@pytest.mark.parametrize("command", ["dms", "simulate", "control"])
def test_binary_config_is_one_line_exit_2(tmp_path: Path, command: str) -> None:
    binary = tmp_path / "c.toml"
    binary.write_bytes(bytes(range(256)) * 8)  # not UTF-8 text
    argv = [command, str(CLIP)] if command == "dms" else [command]
    p = subprocess.run(
        [sys.executable, "-m", "bridge.cli", *argv, "--config", str(binary), "--out", str(tmp_path / "o")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    err = p.stderr.strip()
    assert p.returncode == 2 and err.count("\n") == 0 and "not a text file" in err, err
    assert "UnicodeDecodeError" not in err and not (tmp_path / "o").exists()
