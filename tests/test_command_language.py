"""One command language: ``dms``, ``vision`` and ``run`` read SOURCE by one rule and take the same options."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from bridge.cli import build_parser
from bridge.cli.options import run_options
from dms.errors import DmsError
from dms.session import SourceSpec, parse_source

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("command", ["dms", "vision", "run"])
def test_source_config_and_device_mean_the_same_everywhere(command: str) -> None:
    args = build_parser().parse_args([command, "0", "--config", "my.toml", "--device", "cpu", "--live"])
    assert (args.source, args.config, args.device, args.live) == ("0", Path("my.toml"), "cpu", True)
    assert parse_source(args.source, args.camera) == SourceSpec(camera=0)
    old = build_parser().parse_args([command, "--camera", "2", "--dms-config", "old.toml"])  # hidden aliases
    assert old.config == Path("old.toml") and parse_source(old.source, old.camera) == SourceSpec(camera=2)


def test_run_names_the_controller_configuration_apart() -> None:
    args = build_parser().parse_args(["run", "clip.mp4", "--config", "dms.toml", "--control-config", "ctl.toml"])
    opts = run_options(args)
    assert (opts.config, opts.control_config, opts.source) == (Path("dms.toml"), Path("ctl.toml"), "clip.mp4")
    assert opts.rt_priority == 10 and opts.recording.rrd_path is None
    control = build_parser().parse_args(["control", "--config", "ctl.toml"])
    assert control.config == Path("ctl.toml")  # the controller alone: its own configuration is --config


def test_source_rule(tmp_path: Path) -> None:
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"x")
    assert parse_source(str(clip)) == SourceSpec(path=clip)
    assert parse_source(str(tmp_path)).path == tmp_path
    assert parse_source("12") == SourceSpec(camera=12) and parse_source("12").name == "camera 12"
    assert parse_source("12").stem == "camera12" and parse_source(str(clip)).stem == "clip"
    for bad, match in (
        ("missing.mp4", "no such file"),
        ("-1", "no such file"),
        ("", "give a SOURCE"),
        ("１", "no such file"),
    ):  # a full-width digit is not a camera index
        with pytest.raises(DmsError, match=match):
            parse_source(bad)
    with pytest.raises(DmsError, match="not both"):
        parse_source(str(clip), camera=0)


@pytest.mark.parametrize("argv", [["vision", "missing.mp4"], ["run", "missing.mp4"], ["dms", "missing.mp4"]])
def test_missing_source_is_one_line_and_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    from bridge.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hmvfas {argv[0]}: error: no such file or directory: missing.mp4"]


def test_vision_and_run_take_set_as_dms_does() -> None:
    """--set TABLE.KEY=VALUE means the same dms setting for dms, vision and run (run hands it to vision)."""
    from bridge.cli.options import vision_options
    from dms.config import load_config

    sets = ["face.detect_every_n_frames=5", "source.image_fps=12"]
    for command in ("dms", "vision", "run"):
        args = build_parser().parse_args([command, "0", *(a for s in sets for a in ("--set", s))])
        assert args.sets == sets, command
    vision = vision_options(build_parser().parse_args(["vision", "0", "--set", sets[0]]))
    run = run_options(build_parser().parse_args(["run", "0", "--set", sets[1]]))
    assert (vision.sets, run.sets) == ((sets[0],), (sets[1],))
    cfg = load_config(None, list(vision.sets + run.sets))
    assert (cfg.face.detect_every_n_frames, cfg.source.image_fps) == (5, 12.0)


# ------------------------------------------------------------------ one vocabulary in the help and the README
def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """(command path, parser) for every (sub-)command."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _walk(child, (*path, name))


def _options() -> dict[str, dict[tuple[str, ...], str]]:
    """option -> {command path: metavar} for every visible option that takes a value (no flags, no choices)."""
    found: dict[str, dict[tuple[str, ...], str]] = {}
    for path, parser in _walk(build_parser()):
        for a in parser._actions:
            if a.option_strings and a.help != argparse.SUPPRESS and a.nargs != 0 and not a.choices:
                mv = a.metavar if isinstance(a.metavar, str) else a.dest.upper()
                for opt in a.option_strings:
                    found.setdefault(opt, {})[path] = mv
    return found


NOT_TOML = {"--zenoh-config", "--sumo-config"}  # Zenoh's JSON5, SUMO's .sumocfg
# the same option name for another concept, on purpose
OTHER_CONCEPT = {("--out", ("auth", "init")): "PATH"}  # a credentials file, not an output folder


def test_one_metavar_per_option_across_commands() -> None:
    for opt, by_path in _options().items():
        metavars = {mv for path, mv in by_path.items() if (opt, path) not in OTHER_CONCEPT}
        assert len(metavars) == 1, f"{opt}: {by_path}"
    assert {mv for path, mv in _options()["--out"].items() if (("--out", path)) not in OTHER_CONCEPT} == {"OUT"}
    assert set(_options()["--max-frames"].values()) == {"N"}
    files = {mv for o, d in _options().items() if o.endswith("config") for mv in d.values()}
    assert {mv.partition(".")[0] for mv in files} == {"PATH"}  # PATH.toml, PATH.json5, PATH.sumocfg: never FILE
    toml_options = [d for o, d in _options().items() if o.endswith("config") and o not in NOT_TOML]
    assert {mv for d in toml_options for mv in d.values()} == {"PATH.toml"}


def _texts() -> list[tuple[str, str]]:
    """(where, text) of every description and help string, and the README."""
    texts = [("README.md", (ROOT / "README.md").read_text())]
    for path, parser in _walk(build_parser()):
        where = "hmvfas " + " ".join(path)
        texts.append((where, parser.description or ""))
        texts += [(where, a.help) for a in parser._actions if a.help and a.help != argparse.SUPPRESS]
    return texts


def test_texts_name_options_with_their_metavar() -> None:
    """`--out DIR` in a help text or the README where the option's metavar is OUT is drift: every `--option
    WORD` (WORD in capitals, e.g. OUT, N, PATH.toml) must be one of the option's metavars."""
    options = _options()
    pattern = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)[ =]([A-Z][A-Z_]*(?:\.[a-z0-9]+)?)(?![\w.])")
    bad = []
    for where, text in _texts():
        for m in pattern.finditer(text):
            opt, word = m.group(1), m.group(2)
            if opt not in options:
                continue
            heads = (re.match(r"[A-Z][A-Z_]*(?:\.[a-z0-9]+)?", mv) for mv in options[opt].values())
            if word not in {h.group(0) for h in heads if h}:  # KIND for KIND[,KIND]
                bad.append(f"{where}: {m.group(0)} (metavar {sorted(set(options[opt].values()))})")
    assert not bad, "\n".join(bad)


def test_only_dms_takes_a_folder_of_videos() -> None:
    helps = {
        path[0]: next(a.help for a in parser._actions if a.dest == "source")
        for path, parser in _walk(build_parser())
        if len(path) == 1 and path[0] in ("dms", "vision", "run")
    }
    assert "folder of videos" in helps["dms"]
    assert "folder of videos" not in helps["vision"] and "folder of videos" not in helps["run"]
    assert "dms only" not in " ".join(helps.values())


def test_every_device_option_reads_the_same_values() -> None:
    parsers = {path: p for path, p in _walk(build_parser()) if any("--device" in a.option_strings for a in p._actions)}
    assert {("dms",), ("vision",), ("run",), ("eval", "blinks"), ("eval", "events"), ("eval", "head-pose")} <= set(
        parsers
    )
    for path, parser in parsers.items():
        action = next(a for a in parser._actions if "--device" in a.option_strings)
        assert action.metavar == "auto|cpu|cuda|cuda:N" and not action.choices, path
        assert action.type is not None and action.type("CUDA:1") == "cuda:1"  # as dms reads it
        with pytest.raises(argparse.ArgumentTypeError):
            action.type("gpu")


def test_exit_statuses_in_every_description_include_what_the_command_returns() -> None:
    """A command that can fail (exit 1) says so where its description lists the exit statuses."""
    can_fail = {("dms",), ("control",), ("vision",), ("run",)}
    for path, parser in _walk(build_parser()):
        text = " ".join((parser.description or "").split())
        if path in can_fail:
            assert re.search(r"Exit status: 0 [^.]*?, 1 ", text), f"hmvfas {' '.join(path)}: {text[-300:]}"


def test_eval_json_names_event_frames_as_events_json_does() -> None:
    """`hmvfas eval --json` events and events.json (DriverEvent) use one name per quantity: every *_frame and
    *_s key of an evaluated event is a DriverEvent field (the last frame is `last_frame`, not `offset_frame`)."""
    from dataclasses import fields

    from dms.eval.match import Interval
    from dms.eval.report import _event
    from dms.state.events import DriverEvent

    keys = set(_event(Interval(3, 7, "blink"), 0, 30.0))
    timed = {k for k in keys if k.endswith(("_frame", "_s"))}
    assert timed == {"onset_frame", "last_frame", "onset_s", "offset_s"}
    assert timed <= {f.name for f in fields(DriverEvent)}
    assert _event(Interval(3, 7, "blink"), 0, 30.0)["last_frame"] == 7
