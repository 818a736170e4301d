"""CLI conventions: ``hmvfas --version``, the ``-v/-q`` diagnostics level (inherited by child processes), and
the demo outside the repository."""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from bridge.cli import build_parser, diagnostics_flags, main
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


def _all_parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """The path of every (sub-)command of ``parser``: (), ("dms",), ("scenarios", "run"), ..."""
    found = [path]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                found += _all_parsers(child, (*path, name))
    return found


def _parser_at(path: tuple[str, ...]) -> argparse.ArgumentParser:
    parser = build_parser()
    for name in path:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return parser


COMMAND_PATHS = _all_parsers(build_parser())


@pytest.mark.parametrize("path", COMMAND_PATHS, ids=lambda p: " ".join(p) or "hmvfas")
def test_every_command_takes_v_and_q(path: tuple[str, ...]) -> None:
    options = {s for a in _parser_at(path)._actions for s in a.option_strings}
    assert {"-v", "--verbose", "-q", "--quiet"} <= options


@pytest.mark.parametrize(
    ("argv", "flags"),
    [
        (["-v", "scenarios", "run"], (1, 0)),
        (["scenarios", "run", "-q"], (0, 1)),
        (["scenarios", "-q", "run", "glance_3_5s", "-q"], (0, 2)),  # counted at every level
        (["-q", "dms", "clip.mp4", "-q"], (0, 2)),
        (["auth", "init", "-v", "--out", "x"], (1, 0)),
        (["eval", "blinks", "labels", "-vv"], (2, 0)),
        (["simulate"], (0, 0)),
    ],
)
def test_v_and_q_count_before_and_after_the_command(argv: list[str], flags: tuple[int, int]) -> None:
    args, _ = build_parser().parse_known_args(argv)
    assert diagnostics_flags(args) == flags


def test_quiet_after_the_command_hides_progress(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios", "run", "glance_3_5s"]) == 0
    assert "[1/1] glance_3_5s" in capsys.readouterr().err  # progress at the default level
    try:
        assert main(["scenarios", "run", "glance_3_5s", "-q"]) == 0
        assert capsys.readouterr().err == ""
    finally:
        configure_logging(logging.INFO)


def test_verbose_names_device_weights_native_kernels_and_configuration(tmp_path: Path) -> None:
    """`hmvfas -v dms CLIP`: the debug lines a user needs to tell what ran; each weights line's hash prefix is
    the SHA-256 of the file it names (computed here independently)."""
    cfg = tmp_path / "my.toml"
    cfg.write_text("[pipeline]\ndevice = \"cpu\"\n")
    clip = ROOT / "sample_videos" / "grid_joined_covered.mp4"
    r = subprocess.run(
        [sys.executable, "-m", "bridge.cli", "-v", "dms", str(clip), "--max-frames", "1", "--config", str(cfg),
         "--out", str(tmp_path / "o")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert f"hmvfas: configuration DmsConfig: {cfg.resolve()}" in lines
    assert "hmvfas: device cpu (asked for cpu: --device, else [pipeline] device)" in lines
    weights = [re.fullmatch(r"hmvfas: weights (\w+): (\S+) \(sha256 ([0-9a-f]{12})\.\.\.\) on cpu", ln) for ln in lines]
    found = [m for m in weights if m]
    assert {m[1] for m in found} >= {"blazeface_short"} and len(found) >= 2  # the detector and a landmark net
    for m in found:
        assert hashlib.sha256(Path(m[2]).read_bytes()).hexdigest()[:12] == m[3]
    native = [ln for ln in lines if ln.startswith("hmvfas: native kernels for BlazeFace: ")]
    assert len(native) == 1 and re.search(r": (used|not used) \(.+\)$", native[0])


def test_package_metadata(tmp_path: Path) -> None:
    """What setuptools itself writes into the wheel's METADATA (built here from pyproject.toml, not read back
    from the possibly stale installed copy): an SPDX licence expression (PEP 639), authors, classifiers."""
    from email.parser import Parser

    code = (
        "import sys; from setuptools import build_meta; "
        f"print(build_meta.prepare_metadata_for_build_wheel({str(tmp_path)!r}))"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    meta = Parser().parsestr((tmp_path / r.stdout.strip().splitlines()[-1] / "METADATA").read_text())
    assert meta["License-Expression"] == "Apache-2.0" and meta["License"] is None  # no {text = } table
    assert meta["Author"] or meta["Author-email"]
    classifiers = meta.get_all("Classifier") or []
    assert "Programming Language :: Python :: 3.11" in classifiers
    assert not [c for c in classifiers if c.startswith("License ::")]  # PEP 639: the expression only
    assert meta["Requires-Python"] == ">=3.11"


def test_no_log_message_repeats_the_prefix_the_handler_adds() -> None:
    """The stderr handler writes `hmvfas[ ROLE]: ` before every message (bridge.logs); a message that starts with
    `hmvfas` itself printed "hmvfas: hmvfas: building ..."."""
    import ast

    levels = {"debug", "info", "warning", "error", "exception", "critical"}
    bad = []
    for package in ("bridge", "control", "dms", "models"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if (
                    isinstance(node, ast.Call)
                    and isinstance(node.func, ast.Attribute)
                    and node.func.attr in levels
                    and node.args
                    and isinstance(node.args[0], ast.Constant | ast.JoinedStr)
                ):
                    first = node.args[0]
                    text = first.value if isinstance(first, ast.Constant) else ast.unparse(first)[2:]
                    if isinstance(text, str) and text.lower().startswith("hmvfas"):
                        bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {text[:60]}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    ("argv", "who"),
    [
        (["simulate", "--duration", "1"], "hmvfas simulate"),
        (["scenarios", "run", "--bogus"], "hmvfas scenarios run"),
        (["dms", "clip.mp4", "-q", "--frames", "3"], "hmvfas dms"),
    ],
)
def test_an_unknown_argument_is_reported_by_its_command(
    argv: list[str], who: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith(f"usage: {who} ") and err[-1].startswith(f"{who}: error: unrecognized arguments: ")
