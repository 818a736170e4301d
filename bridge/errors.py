"""Errors raised by the bridge package that the CLI reports as one line."""


class BridgeError(Exception):
    """A messaging, session or recording problem the user can act on (message is one line)."""
