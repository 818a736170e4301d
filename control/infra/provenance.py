"""Provenance of an output folder: what produced it, recorded in its ``summary.json`` as a ``provenance`` block.

One builder for every command that writes a summary (``dms``, ``vision``, ``control``, ``run``, ``simulate``,
``scenarios run``): :func:`build_provenance` assembles

- ``hmvfas_version`` and ``command``; ``created_utc``;
- ``config_file`` (the ``--config`` TOML as given, its absolute path and SHA-256; None for the defaults),
  ``overrides`` (the ``--set`` assignments in order), ``config`` (every effective value) and ``config_changed``
  (the dotted keys whose value differs from the defaults, with both values);
- ``inputs``: per input file its absolute path, size, SHA-256 of its first MiB and frame count where known
  (:func:`file_identity`; a folder of images: file count, total size and a hash of its listing);
- ``models``: name, file and SHA-256 of each weight file used (the dms package fills these in);
- ``runtime``: Python, platform, machine, the versions of numpy, torch and the other libraries that shape results;
- any further named blocks a package adds (``extra``: e.g. which native face path ran and why).

The assembly is pure (:func:`build_provenance` takes the runtime and the time when given); the file and runtime
probes are separate functions. :func:`read_provenance` and :func:`format_provenance` are what ``hmvfas info``
prints. Standard library only (a leaf every package may import).
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

PROVENANCE_KEY = "provenance"
SCHEMA = "hmvfas.provenance/1"
HEAD_BYTES = 1 << 20  # inputs are identified by the hash of their first MiB (fast on a 10 GB video)
# libraries whose version can change a result (decoding, arithmetic, the networks) or the outputs' format
RUNTIME_PACKAGES: tuple[str, ...] = ("numpy", "torch", "opencv-python-headless", "opencv-python", "pyarrow", "scipy")


@dataclass(frozen=True)
class Invocation:
    """How a command was asked to run: its name, the ``--config`` file (None: the defaults) and the ``--set``
    overrides in the order given."""

    command: str
    config_file: str | None = None
    overrides: tuple[str, ...] = field(default_factory=tuple)


def hmvfas_version() -> str:
    try:
        return metadata.version("hmvfas")
    except metadata.PackageNotFoundError:  # a source tree that was never installed
        return "unknown (not installed)"


def sha256_head(path: str | os.PathLike[str], limit: int = HEAD_BYTES) -> str:
    """SHA-256 of the first ``limit`` bytes of a file (all of it when shorter)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        h.update(fh.read(limit))
    return h.hexdigest()


def file_identity(path: str | os.PathLike[str], *, frame_count: int | None = None) -> dict[str, Any]:
    """A file's identity: absolute path, size, SHA-256 of its first MiB, frame count (None when unknown); a
    folder: file count, total size and the SHA-256 of its sorted ``name<TAB>size`` listing. A path that cannot
    be read gives its path and ``error``."""
    p = Path(os.path.abspath(path))
    out: dict[str, Any] = {"path": str(p)}
    try:
        if p.is_dir():
            entries = sorted((f.name, f.stat().st_size) for f in p.iterdir() if f.is_file())
            listing = "".join(f"{name}\t{size}\n" for name, size in entries)
            out.update(
                kind="folder",
                files=len(entries),
                size_bytes=sum(size for _, size in entries),
                sha256_listing=hashlib.sha256(listing.encode("utf-8", "surrogateescape")).hexdigest(),
            )
        else:
            out.update(kind="file", size_bytes=p.stat().st_size, sha256_first_mib=sha256_head(p))
    except OSError as exc:
        out["error"] = exc.strerror or str(exc)
    out["frame_count"] = frame_count
    return out


def runtime_identity(packages: Sequence[str] = RUNTIME_PACKAGES) -> dict[str, Any]:
    """Python, platform and the installed versions of ``packages`` (those not installed are left out); read from
    the installed metadata, nothing is imported."""
    versions: dict[str, str] = {}
    for name in packages:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return {
        "python": platform.python_version(),
        "implementation": sys.implementation.name,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "packages": versions,
    }


def config_file_identity(path: str | None) -> dict[str, Any] | None:
    """The ``--config`` file as given, its absolute path and SHA-256 (None: no file, the defaults)."""
    if path is None:
        return None
    out: dict[str, Any] = {"given": str(path), "path": os.path.abspath(path)}
    try:
        out["sha256"] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        out["error"] = exc.strerror or str(exc)
    return out


def changed_settings(config: Mapping[str, Any], defaults: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"table.key": {"value": v, "default": d}}`` for every setting of ``config`` that differs from
    ``defaults`` (nested mappings are tables)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        default = defaults.get(key)
        if isinstance(value, Mapping):
            out.update(changed_settings(value, default if isinstance(default, Mapping) else {}, f"{name}."))
        elif _plain(value) != _plain(default):
            out[name] = {"value": _plain(value), "default": _plain(default)}
    return out


def _plain(value: Any) -> Any:
    """Tuples as lists (as JSON has them), so a value and its JSON reading compare equal."""
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def build_provenance(
    invocation: Invocation,
    *,
    config: Mapping[str, Any],
    defaults: Mapping[str, Any] | None = None,
    inputs: Sequence[Mapping[str, Any]] = (),
    models: Sequence[Mapping[str, Any]] = (),
    extra: Mapping[str, Any] | None = None,
    runtime: Mapping[str, Any] | None = None,
    created_utc: str | None = None,
    version: str | None = None,
) -> dict[str, Any]:
    """The ``provenance`` block (pure when ``runtime``, ``created_utc`` and ``version`` are given). ``config``
    and ``defaults`` are the effective configuration and the defaults as nested mappings (``dataclasses.asdict``
    of the config dataclass); ``extra`` adds named blocks (they may not replace the standard keys)."""
    block: dict[str, Any] = {
        "schema": SCHEMA,
        "hmvfas_version": version if version is not None else hmvfas_version(),
        "command": invocation.command,
        "created_utc": created_utc if created_utc is not None else utc_now(),
        "config_file": config_file_identity(invocation.config_file),
        "overrides": list(invocation.overrides),
        "config_changed": changed_settings(config, defaults) if defaults is not None else None,
        "config": {k: _plain_tree(v) for k, v in config.items()},
        "inputs": [dict(i) for i in inputs],
        "models": [dict(m) for m in models],
        "runtime": dict(runtime) if runtime is not None else runtime_identity(),
    }
    for key, value in (extra or {}).items():
        if key in block:
            raise ValueError(f"provenance block {key!r} would replace a standard key")
        block[key] = value
    return block


def _plain_tree(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain_tree(v) for k, v in value.items()}
    return _plain(value)


# -- reading it back (hmvfas info)

SUMMARY_NAMES: tuple[str, ...] = ("summary.json", "batch_summary.json")


def find_summaries(folder: str | os.PathLike[str], max_depth: int = 3) -> list[Path]:
    """The summary files in ``folder`` and its subfolders up to ``max_depth`` levels (an ``hmvfas run`` folder
    holds ``control/`` and ``vision/``; a batch one folder per video), the top ones first, hidden folders skipped."""
    root = Path(folder)
    found: list[Path] = []
    for here, dirs, files in os.walk(root):
        depth = len(Path(here).relative_to(root).parts)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")) if depth < max_depth else []
        found += [Path(here) / n for n in SUMMARY_NAMES if n in files]
    return sorted(found, key=lambda p: (len(p.relative_to(root).parts), p.as_posix()))


def format_provenance(block: Mapping[str, Any], *, full_config: bool = False) -> list[str]:
    """The block as indented text lines (what ``hmvfas info`` prints for one summary)."""
    lines = [
        f"  produced by: hmvfas {block.get('hmvfas_version')} `{block.get('command')}` at {block.get('created_utc')}"
    ]
    cfg_file = block.get("config_file")
    lines.append(
        f"  config file: {cfg_file.get('path')} (sha256 {str(cfg_file.get('sha256', '?'))[:16]})"
        if isinstance(cfg_file, Mapping)
        else "  config file: none (defaults)"
    )
    overrides = block.get("overrides") or []
    lines.append("  overrides:   " + (" ".join(f"--set {o}" for o in overrides) if overrides else "none"))
    changed = block.get("config_changed")
    if isinstance(changed, Mapping):
        lines.append(f"  settings changed from the defaults: {len(changed) or 'none'}")
        lines += [f"    {k} = {v.get('value')!r} (default {v.get('default')!r})" for k, v in changed.items()]
    if full_config:
        lines.append("  configuration:")
        lines += [f"    {k} = {v!r}" for k, v in _flatten(block.get("config") or {}).items()]
    for item in block.get("inputs") or []:
        if item.get("kind") == "folder":
            ident = f"folder, {item.get('files')} files, {item.get('size_bytes')} bytes"
        elif item.get("error"):
            ident = f"unreadable: {item.get('error')}"
        else:
            ident = f"{item.get('size_bytes')} bytes, sha256(first MiB) {str(item.get('sha256_first_mib'))[:16]}"
        frames = f", {item['frame_count']} frames" if item.get("frame_count") is not None else ""
        lines.append(f"  input:       {item.get('path') or item.get('camera')} ({ident}{frames})")
    for m in block.get("models") or []:
        lines.append(f"  model:       {m.get('name')} {m.get('file')} sha256 {str(m.get('sha256'))[:16]}")
    rt = block.get("runtime") or {}
    pkgs = ", ".join(f"{k} {v}" for k, v in (rt.get("packages") or {}).items())
    lines.append(f"  runtime:     Python {rt.get('python')} on {rt.get('platform')}" + (f"; {pkgs}" if pkgs else ""))
    standard = {"schema", "hmvfas_version", "command", "created_utc", "config_file", "overrides", "config_changed"}
    standard |= {"config", "inputs", "models", "runtime"}
    for key, value in block.items():
        if key not in standard:
            lines.append(f"  {key}: {value}")
    return lines


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
