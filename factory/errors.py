"""The factory's user-facing error: its message is one line naming the thing and the fix."""

from common.errors import UserError


class FactoryError(UserError):
    """Bad capture, scene, NeRF or triplet input; shown at the CLI without a traceback."""
