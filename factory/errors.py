"""The factory's user-facing error: its message is one line naming the thing and the fix."""


class FactoryError(RuntimeError):
    """Bad capture, scene, NeRF or triplet input; shown at the CLI without a traceback."""
