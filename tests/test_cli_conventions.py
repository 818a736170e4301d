"""CLI conventions: ``hmvfas --version``, the ``-v/-q`` diagnostics level (inherited by child processes), and
the demo outside the repository."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from bridge.cli import main
from bridge.logs import LEVEL_ENV, configure_logging, level_from_flags

ROOT = Path(__file__).resolve().parents[1]


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"hmvfas {version('hmvfas')}"


@pytest.mark.parametrize(
    ("verbose", "quiet", "level"),
    [
        (0, 0, logging.INFO),
        (1, 0, logging.DEBUG),
        (2, 0, logging.DEBUG),
        (0, 1, logging.WARNING),
        (0, 2, logging.ERROR),
        (1, 1, logging.WARNING),
    ],
)
def test_level_from_flags(verbose: int, quiet: int, level: int) -> None:
    assert level_from_flags(verbose, quiet) == level


def test_child_follows_the_parent_level(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(LEVEL_ENV, "INFO")
    try:
        assert configure_logging(logging.WARNING) == logging.WARNING
        assert os.environ[LEVEL_ENV] == "WARNING"
        child = (
            "import logging; from bridge.logs import configure_logging; configure_logging(role='vision'); "
            "log = logging.getLogger('hmvfas.vision'); log.info('status'); log.warning('no controller')"
        )
        r = subprocess.run([sys.executable, "-c", child], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stderr.splitlines() == ["hmvfas vision: no controller"]  # INFO hidden, prefix names the role
    finally:
        configure_logging(logging.INFO)


def test_demo_outside_the_repository_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)  # as after `pip install hmvfas`: no sample_videos/ here
    assert main(["demo", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "hmvfas demo SOURCE" in err[0] and "is not here" in err[0]
    assert not (tmp_path / "o").exists()  # nothing ran


@pytest.mark.parametrize(
    "argv",
    [
        ["scenarios", "run", "--json", "glance_3_5s"],
        ["scenarios", "list"],
        ["simulate", "--controller", "pid", "--reaction-time", "1.0"],
        ["--help"],
        ["simulate", "--print-config"],
    ],
)
def test_a_closed_stdout_ends_quietly(argv: list[str]) -> None:
    """`hmvfas ... | head` where head has already gone: a real pipe whose read end is closed before the command
    writes (EPIPE on the first write, as Python ignores SIGPIPE): no traceback, nothing on stderr but the
    command's own diagnostics, exit 141 (128 + SIGPIPE, what a shell reports)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        r = subprocess.run(
            [sys.executable, "-m", "bridge.cli", "-q", *argv],
            cwd=ROOT, stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120,
        )
    finally:
        os.close(write_end)
    # argparse's own printing (--help) swallows the write error and exits 0; everything else is 141
    assert r.returncode == (0 if argv == ["--help"] else 141), r.stderr
    assert r.stderr == ""  # -q: no progress lines; and no BrokenPipeError, no "Exception ignored"
