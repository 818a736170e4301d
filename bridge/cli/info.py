"""``hmvfas info OUT``: what produced an output folder, read from the ``provenance`` blocks of its summaries.

Any folder a command wrote (``dms``, a batch, ``vision``, ``control``, ``run``, ``simulate``, ``scenarios run``)
or one ``summary.json``: for each summary found (the folder and its subfolders, 3 levels: a run's ``control/``
and ``vision/``, a batch's per-video folders) the hmvfas version and command, the configuration file and
``--set`` overrides, the settings that differ from the defaults, the inputs (path, size, SHA-256 of the first
MiB, frames), the weight files (SHA-256) and the runtime. Summaries that share their configuration, models and
runtime with the one printed before them print only their inputs. Reads JSON only (no torch, fast).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bridge.errors import BridgeError
from control.infra.provenance import PROVENANCE_KEY, find_summaries, format_provenance

DESCRIPTION = __doc__.split("\n\n", 1)[1].split("\n\n")[0].replace("\n", " ") if __doc__ else ""
_SHARED = ("hmvfas_version", "command", "config_file", "overrides", "config", "models", "runtime")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "info",
        help="what produced an output folder: version, configuration, overrides, inputs, models",
        description="Print the provenance of an output folder (or of one summary.json): " + DESCRIPTION,
    )
    p.add_argument("out", type=Path, metavar="OUT", help="an output folder, or a summary.json")
    p.add_argument("--json", action="store_true", help="print {summary path: provenance block} as JSON")
    p.add_argument("--full-config", action="store_true", help="also print every effective setting")
    p.set_defaults(func=handle)


def read_provenance(path: Path) -> Mapping[str, Any] | None:
    """The ``provenance`` block of a summary file (None when it has none); BridgeError when unreadable."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BridgeError(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    block = data.get(PROVENANCE_KEY) if isinstance(data, dict) else None
    return block if isinstance(block, Mapping) else None


def _summaries(out: Path) -> list[Path]:
    if out.is_file():
        return [out]
    if not out.is_dir():
        raise BridgeError(f"no such output folder or file: {out}")
    found = find_summaries(out)
    if not found:
        raise BridgeError(f"no summary.json in {out} or its subfolders (not an hmvfas output folder?)")
    return found


def handle(args: argparse.Namespace) -> int:
    out: Path = args.out
    paths = _summaries(out)
    base = out if out.is_dir() else out.parent
    blocks = {p.relative_to(base).as_posix(): read_provenance(p) for p in paths}
    if args.json:
        print(json.dumps(blocks, indent=2))
        return 0
    previous: Mapping[str, Any] | None = None
    for name, block in blocks.items():
        print(f"{name}:")
        if block is None:
            print("  no provenance (written by an hmvfas without it)")
            continue
        if previous is not None and all(block.get(k) == previous.get(k) for k in _SHARED) and not args.full_config:
            lines = [line for line in format_provenance(block) if line.startswith("  input:")]
            print("\n".join(lines or ["  no inputs"]))
            print("  (version, configuration, models and runtime as above)")
        else:
            print("\n".join(format_provenance(block, full_config=args.full_config)))
        previous = block
    return 0
