"""control.infra.tomlconfig: TOML -> frozen dataclasses with types, units and ranges; one-line errors; TOML out."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

from control.infra.tomlconfig import apply, check, load, parse_assignment, section, setting, to_toml


class ConfError(Exception):
    pass


@dataclass(frozen=True)
class Clock:
    """The clock."""

    dt_s: float = setting(0.01, "integration step", "s", lo=0.0, hi=1.0, lo_open=True)
    steps: int = setting(10, "number of steps", lo=1)
    gains: tuple[float, float] = setting((1.0, 2.0), "two gains", "1/s", lo=0.0)
    weights: tuple[float, ...] = setting((0.5,), "any number of weights", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class Run:
    device: str = setting("auto", "where to run", choices=("auto", "cpu", "cuda"))
    verbose: bool = setting(False, "say more")
    name: str = setting('a "quoted" \\ name', "free text")


@dataclass(frozen=True)
class Conf:
    clock: Clock = section(Clock)
    run: Run = section(Run, "how to run")


def _err(**kwargs: object) -> str:
    with pytest.raises(ConfError) as info:
        load(Conf(), ConfError, **kwargs)  # type: ignore[arg-type]
    message = str(info.value)
    assert "\n" not in message
    return message


def test_defaults_file_and_set_overrides_in_order(tmp_path: Path) -> None:
    assert load(Conf(), ConfError) == Conf()
    f = tmp_path / "c.toml"
    f.write_text("[clock]\ndt_s = 1\nweights = [0.1, 0.2, 0.3]\n[run]\ndevice = 'cpu'\n")
    cfg = load(Conf(), ConfError, f, ["clock.steps=3", "run.device=cuda", "clock.gains=[4, 5]"])
    assert cfg.clock == Clock(dt_s=1.0, steps=3, gains=(4.0, 5.0), weights=(0.1, 0.2, 0.3))
    assert isinstance(cfg.clock.dt_s, float) and cfg.run.device == "cuda"  # a bare word is a string
    assert load(Conf(), ConfError, overrides={"run": {"verbose": True}}).run.verbose is True


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (["clock.dt=1"], "unknown key clock.dt (known in [clock]: dt_s, gains, steps, weights)"),
        (["clock.dt_s=0"], "clock.dt_s = 0.0 out of range: must be > 0"),
        (["clock.dt_s=nan"], "clock.dt_s = nan is not a finite number"),  # TOML nan, not the string "nan"
        (["clock.dt_s=inf"], "clock.dt_s"),
        (["clock.steps=1.5"], "clock.steps must be an integer, got 1.5"),
        (["clock.steps=true"], "clock.steps must be an integer, got True"),
        (["clock.gains=[1]"], "clock.gains must be an array of 2 values, got 1"),
        (["clock.gains=[1, -1]"], "clock.gains[1] = -1.0 out of range: must be >= 0"),
        (["clock.weights=[2]"], "clock.weights[0] = 2.0 out of range: must be <= 1"),
        (["run.device=tpu"], "run.device must be one of auto, cpu, cuda, got 'tpu'"),
        (["run.verbose=1"], "run.verbose must be true or false, got 1"),
        (["clock=1"], "expected section.key=value"),
        (["clock.dt_s=[1,"], "cannot parse the value of clock.dt_s"),
        ({"clocks": {"dt_s": 1}}, "unknown table [clocks] (known: clock, run)"),
        ({"clock": 3}, "clock must be a table"),
    ],
)
def test_bad_settings_are_one_line_errors(overrides: object, needle: str) -> None:
    assert needle in _err(overrides=overrides)


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"[clock\n", "invalid TOML in"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\xff", "is not a text file"),
        (b"a = 1\x00\n", "is not a text file"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path: Path, content: bytes, needle: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_bytes(content)
    assert needle in _err(path=f)


def test_missing_file_and_folder(tmp_path: Path) -> None:
    assert "config file not found" in _err(path=tmp_path / "none.toml")
    assert "is a folder" in _err(path=tmp_path)


def test_to_toml_is_commented_valid_and_loads_back() -> None:
    cfg = load(Conf(), ConfError, overrides=["clock.weights=[0.25, 1]", "run.verbose=true"])
    text = to_toml(cfg, "header line")
    assert text.startswith("# header line\n")
    lines = text.splitlines()
    assert "[run]  # how to run" in lines and "[clock]  # The clock." in lines
    dt_line = next(line for line in lines if line.startswith("dt_s = "))
    assert dt_line.split("#", 1)[1].strip() == "integration step [s] (0, 1]"
    assert next(line for line in lines if line.startswith("device = ")).endswith(
        "# where to run one of auto | cpu | cuda"
    )
    assert next(line for line in lines if line.startswith("steps = ")).endswith("[1, inf)")
    data = tomllib.loads(text)
    assert data["run"]["name"] == 'a "quoted" \\ name' and data["clock"]["weights"] == [0.25, 1.0]
    assert check(apply(Conf(), data, ConfError), ConfError) == cfg


def test_parse_assignment_values() -> None:
    assert parse_assignment("a.b=[1, 2]", ConfError) == ("a.b", [1, 2])
    assert parse_assignment(" a.b = 'x y' ", ConfError) == ("a.b", "x y")
    assert parse_assignment("a.b.c=cuda:1", ConfError) == ("a.b.c", "cuda:1")
    with pytest.raises(ConfError):
        parse_assignment("a.=1", ConfError)


def test_integer_out_of_range_is_shown_as_written() -> None:
    assert "clock.steps = 0 out of range: must be >= 1" in _err(overrides=["clock.steps=0"])


@dataclass(frozen=True)
class Either:
    mode: bool | str = setting("auto", "true, false or a named mode", choices=("auto", "fast"))


@dataclass(frozen=True)
class EitherConf:
    run: Either = section(Either)


@pytest.mark.parametrize(
    ("assignment", "expected"),
    [("run.mode=true", True), ("run.mode=false", False), ("run.mode=fast", "fast"), ('run.mode="auto"', "auto")],
)
def test_union_setting_takes_either_type(assignment: str, expected: bool | str):
    cfg = load(EitherConf(), ConfError, overrides=[assignment])
    assert cfg.run.mode == expected and type(cfg.run.mode) is type(expected)
    text = to_toml(cfg)
    assert apply(EitherConf(), tomllib.loads(text), ConfError) == cfg  # round trip, the bool stays a bool


@pytest.mark.parametrize(
    ("assignment", "message"),
    [
        ("run.mode=3", "--set: run.mode must be true or false or a string, got 3"),
        ("run.mode=slow", "run.mode must be one of auto, fast, got 'slow'"),
    ],
)
def test_union_setting_refuses_other_values_in_one_line(assignment: str, message: str):
    with pytest.raises(ConfError) as err:
        load(EitherConf(), ConfError, overrides=[assignment])
    assert str(err.value) == message
