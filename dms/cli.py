"""Sub-commands of the dms package: ``hmvfas dms`` (the pipeline) and ``hmvfas eval`` (evaluations)."""

from __future__ import annotations

from typing import Any


def register(sub: Any) -> None:
    # lazy: the command's code loads when it runs (CLI start-up)
    from dms import pipeline_cli
    from dms.eval import cli as eval_cli

    pipeline_cli.register(sub)
    eval_cli.register(sub)
