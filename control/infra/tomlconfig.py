"""Typed TOML configuration: frozen dataclasses with types, units and ranges, loaded from TOML.

One mechanism for every package. A configuration is a frozen dataclass whose fields are *sections* (frozen
dataclasses, TOML tables) or *settings* (bool, int, float, str, a tuple of them, or a union such as
``bool | str``: a value of either type, strings checked against the choices). The dataclasses are the
one place where defaults live; a setting documents itself in one line::

    @dataclass(frozen=True)
    class SimParams:
        dt_s: float = setting(0.01, "integration step", "s", lo=0.0, hi=1.0, lo_open=True)

    @dataclass(frozen=True)
    class Config:
        sim: SimParams = section(SimParams)

:func:`load` starts from the defaults (or ``base``), applies a TOML file, then ``--set section.key=value``
overrides, all through :func:`apply` (unknown tables and keys rejected, types checked, ints accepted for floats,
arrays become tuples), then checks every range and choice (:func:`check`). Every problem is one line raised as
the caller's error type (``error=ControlError``...), never a traceback: a missing, unreadable, binary or
malformed file, a misspelt key, a wrong type, a value out of range. :func:`to_toml` prints a configuration as
valid TOML with each setting's description, unit and range as a comment; it loads back to the same value.

Standard library only (:mod:`infra` is a leaf every package may import).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import Field, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
ErrorFactory = Callable[[str], Exception]
SPEC_KEY = "infra.setting"
_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_.:/+-]*")


@dataclass(frozen=True)
class Spec:
    """What a setting means: description, unit (``"1"`` for dimensionless), range and allowed strings."""

    doc: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()

    def range_text(self) -> str:
        if self.choices:
            return " | ".join(self.choices)
        if self.lo is None and self.hi is None:
            return ""
        left = "(" if self.lo_open or self.lo is None else "["
        right = ")" if self.hi_open or self.hi is None else "]"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        return f"{left}{lo}, {hi}{right}"


def setting(
    default: Any,
    doc: str,
    unit: str = "",
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] = (),
) -> Any:
    """A dataclass field holding one setting: its default, a one-line description, its unit and valid range
    (``lo``/``hi``, inclusive unless ``*_open``; for tuples each element) or allowed strings (``choices``)."""
    spec = Spec(doc=doc, unit=unit, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices)
    return field(default=default, metadata={SPEC_KEY: spec})


def section(factory: Callable[[], Any], doc: str = "") -> Any:
    """A dataclass field holding a sub-table (``factory`` builds its defaults; a lazy factory is allowed)."""
    return field(default_factory=factory, metadata={SPEC_KEY: Spec(doc=doc)})


def spec_of(f: Field[Any]) -> Spec | None:
    spec = f.metadata.get(SPEC_KEY)
    return spec if isinstance(spec, Spec) else None


# ------------------------------------------------------------------------------------------------ reading


def read_toml(path: str | Path, error: ErrorFactory) -> dict[str, Any]:
    """Parse the TOML file at ``path``; any problem (missing, a folder, unreadable, not UTF-8 text, malformed)
    is one line raised through ``error``."""
    p = Path(path).expanduser()
    try:
        text = p.read_bytes().decode("utf-8")
        if "\x00" in text:
            raise UnicodeDecodeError("utf-8", b"\x00", 0, 1, "NUL byte")
        return tomllib.loads(text)
    except FileNotFoundError:
        raise error(f"config file not found: {p}") from None
    except IsADirectoryError:
        raise error(f"config {p} is a folder, not a TOML file") from None
    except OSError as exc:
        raise error(f"cannot read config {p}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"config {p} is not a text file (TOML must be UTF-8 text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"invalid TOML in {p}: {exc}") from None


def parse_assignment(text: str, error: ErrorFactory) -> tuple[str, Any]:
    """``section.key=value`` -> (``"section.key"``, value). The value is TOML (``0.4``, ``true``,
    ``[1, 2]``, ``"cpu"``); a bare word such as ``cpu`` is taken as a string."""
    lhs, sep, rhs = text.partition("=")
    dotted, rhs = lhs.strip(), rhs.strip()
    if not sep or "." not in dotted or not all(dotted.split(".")):
        raise error(f"expected section.key=value, got {text!r}")
    try:
        value = tomllib.loads(f"v = {rhs}")["v"]
    except tomllib.TOMLDecodeError:
        if not _BARE_WORD.fullmatch(rhs) or rhs in ("true", "false", "nan", "inf"):
            raise error(f"cannot parse the value of {dotted}: {rhs!r}") from None
        value = rhs
    return dotted, value


def assignments_to_mapping(dotted: Sequence[tuple[str, Any]]) -> dict[str, Any]:
    """[("a.b", 1), ("a.c", 2)] -> {"a": {"b": 1, "c": 2}} (later assignments win)."""
    out: dict[str, Any] = {}
    for path, value in dotted:
        *tables, key = path.split(".")
        node = out
        for name in tables:
            node = node.setdefault(name, {})
        node[key] = value
    return out


# ------------------------------------------------------------------------------------------- applying


def _hints(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except NameError:  # a container whose sections are only named for type checkers (lazy imports)
        return {}


_TYPE_WORDS: dict[Any, str] = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _coerce(value: Any, tp: Any, key: str, error: ErrorFactory) -> Any:
    origin = typing.get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool):
            raise error(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(f"{key} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise error(f"{key} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise error(f"{key} must be a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise error(f"{key} must be an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(value)
        elif len(value) != len(args):
            raise error(f"{key} must be an array of {len(args)} values, got {len(value)}")
        else:
            item_types = list(args)
        return tuple(
            _coerce(v, t, f"{key}[{i}]", error) for i, (v, t) in enumerate(zip(value, item_types, strict=True))
        )
    if origin in (typing.Union, types.UnionType):
        arms = typing.get_args(tp)
        refused = type(error(""))  # the caller's error type: an arm that refuses the value raises it
        for arm in arms:
            try:
                return _coerce(value, arm, key, error)
            except refused:
                continue
        names = " or ".join(_TYPE_WORDS.get(a, getattr(a, "__name__", str(a))) for a in arms)
        raise error(f"{key} must be {names}, got {value!r}")
    raise error(f"{key}: unsupported setting type {tp!r}")


def apply(cfg: T, data: Mapping[str, Any], error: ErrorFactory, where: str = "config") -> T:
    """``cfg`` with the nested mapping ``data`` (a parsed TOML document or table) applied; unknown tables and
    keys and wrong types are errors naming the dotted key. The result is not range-checked (see :func:`check`)."""
    return _apply(cfg, data, error, where, prefix="")


def _apply(cfg: T, data: Mapping[str, Any], error: ErrorFactory, where: str, prefix: str) -> T:
    if not is_dataclass(cfg) or isinstance(cfg, type):
        raise TypeError(f"{type(cfg).__name__} is not a dataclass instance")
    by_name = {f.name: f for f in fields(cfg)}
    hints: dict[str, Any] | None = None
    changes: dict[str, Any] = {}
    for name, value in data.items():
        key = f"{prefix}{name}"
        f = by_name.get(name)
        current = getattr(cfg, name, None) if f is not None else None
        is_table = is_dataclass(current) and not isinstance(current, type)
        if f is None:
            kind = "table" if isinstance(value, Mapping) else "key"
            shown = f"[{key}]" if kind == "table" else key
            scope = f" in [{prefix[:-1]}]" if prefix else ""
            raise error(f"{where}: unknown {kind} {shown} (known{scope}: {', '.join(sorted(by_name))})")
        if is_table:
            if not isinstance(value, Mapping):
                raise error(f"{where}: {key} must be a table [{key}], got {value!r}")
            changes[name] = _apply(current, value, error, where, prefix=f"{key}.")
            continue
        if hints is None:
            hints = _hints(type(cfg))
        if name not in hints:
            raise error(f"{where}: {key}: the type of this setting is unknown")
        changes[name] = _coerce(value, hints[name], f"{where}: {key}" if where else key, error)
    try:
        return replace(cfg, **changes)
    except (TypeError, ValueError) as exc:
        raise error(f"{where}: invalid [{prefix[:-1] or 'config'}]: {exc}") from None


def _check_number(key: str, value: float, spec: Spec, error: ErrorFactory) -> None:
    if not math.isfinite(value):
        raise error(f"{key} = {value!r} is not a finite number")
    if spec.lo is not None and (value < spec.lo or (spec.lo_open and value == spec.lo)):
        raise error(f"{key} = {value!r} out of range: must be {'>' if spec.lo_open else '>='} {spec.lo:g}")
    if spec.hi is not None and (value > spec.hi or (spec.hi_open and value == spec.hi)):
        raise error(f"{key} = {value!r} out of range: must be {'<' if spec.hi_open else '<='} {spec.hi:g}")


def check(cfg: T, error: ErrorFactory, prefix: str = "") -> T:
    """Check every setting of ``cfg`` (recursively) against its range or choices; ``cfg`` unchanged when valid."""
    for f in fields(cfg):  # type: ignore[arg-type]
        value = getattr(cfg, f.name)
        key = f"{prefix}{f.name}"
        if is_dataclass(value) and not isinstance(value, type):
            check(value, error, f"{key}.")
            continue
        spec = spec_of(f)
        items = value if isinstance(value, tuple) else (value,)
        for i, item in enumerate(items):
            item_key = f"{key}[{i}]" if isinstance(value, tuple) else key
            if isinstance(item, bool):
                continue
            if isinstance(item, int | float):
                if isinstance(item, float) and not math.isfinite(item):
                    raise error(f"{item_key} = {item!r} is not a finite number")
                if spec is not None:
                    _check_number(item_key, item, spec, error)
            elif isinstance(item, str) and spec is not None and spec.choices and item not in spec.choices:
                raise error(f"{item_key} must be one of {', '.join(spec.choices)}, got {item!r}")
    return cfg


def load(
    defaults: T,
    error: ErrorFactory,
    path: str | Path | None = None,
    overrides: Sequence[str] | Mapping[str, Any] | None = None,
) -> T:
    """``defaults``, then the TOML file at ``path`` (if any), then ``overrides`` (``"section.key=value"``
    strings as from ``--set``, or a nested mapping), range-checked. Raises ``error(one line)`` on any problem."""
    cfg = defaults
    if path is not None:
        cfg = apply(cfg, read_toml(path, error), error, where=str(path))
    if overrides is None:
        mapping: Mapping[str, Any] = {}
    elif isinstance(overrides, Mapping):
        mapping = overrides
    else:
        mapping = assignments_to_mapping([parse_assignment(text, error) for text in overrides])
    if mapping:
        cfg = apply(cfg, mapping, error, where="--set")
    return check(cfg, error)


# ---------------------------------------------------------------------------------------------- printing


def toml_value(value: Any) -> str:
    """One value in TOML syntax (bool, int, float, str, or a tuple/list of them)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"TOML settings must be finite, got {value!r}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _comment(spec: Spec | None) -> str:
    if spec is None:
        return ""
    parts = [spec.doc] if spec.doc else []
    if spec.unit:
        parts.append(f"[{spec.unit}]")
    rng = spec.range_text()
    if rng:
        parts.append(f"one of {rng}" if spec.choices else rng)
    return "  # " + " ".join(parts) if parts else ""


def to_toml(cfg: Any, header: str = "") -> str:
    """``cfg`` as valid TOML: one table per section, each setting with its description, unit and range as a
    comment. ``tomllib.loads`` of the result applied with :func:`apply` gives ``cfg`` back."""
    lines: list[str] = [f"# {line}" if line else "#" for line in header.splitlines()]
    _emit(cfg, "", lines)
    return "\n".join(lines).strip("\n") + "\n"


def _emit(cfg: Any, prefix: str, lines: list[str]) -> None:
    scalars: list[tuple[str, str, str]] = []
    tables: list[tuple[Field[Any], Any]] = []
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value) and not isinstance(value, type):
            tables.append((f, value))
        else:
            scalars.append((f.name, toml_value(value), _comment(spec_of(f))))
    width = max((len(n) + len(v) + 3 for n, v, _ in scalars), default=0)
    for name, value, comment in scalars:
        lines.append(f"{name} = {value}".ljust(width) + comment if comment else f"{name} = {value}")
    for f, value in tables:
        spec = spec_of(f)
        doc = spec.doc if spec is not None and spec.doc else (type(value).__doc__ or "").strip().split("\n")[0]
        lines.append("")
        lines.append(f"[{prefix}{f.name}]" + (f"  # {doc}" if doc else ""))
        _emit(value, f"{prefix}{f.name}.", lines)
