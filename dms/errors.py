"""Errors raised by the dms package that the CLI reports as one line."""


class DmsError(Exception):
    """A source, configuration or input problem the user can act on (message is one line)."""
