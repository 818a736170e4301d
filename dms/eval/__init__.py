"""``hmvfas eval``: scoring the pipeline's events against labels.

``match`` (interval matching, F1), ``blinks`` (one clip traced and scored), ``jobs`` (clips traced in parallel),
``report`` (text and JSON), ``plots`` (per-clip timelines) and ``cli`` (the subcommand)."""
