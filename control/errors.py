"""Errors raised by the control package that the CLI reports as one line."""


class ControlError(Exception):
    """A scenario, configuration or parameter problem the user can act on (message is one line)."""
