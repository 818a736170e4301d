"""Errors raised by the models package that the CLI reports as one line."""


class ModelError(Exception):
    """A model, weight file or input frame problem the user can act on (message is one line)."""
