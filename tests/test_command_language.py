"""One command language: ``dms``, ``vision`` and ``run`` read SOURCE by one rule and take the same options."""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.cli import build_parser
from bridge.cli.options import run_options
from dms.errors import DmsError
from dms.session import SourceSpec, parse_source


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
