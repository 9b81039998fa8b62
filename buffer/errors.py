"""The buffer's user-facing errors: one line naming the store and the fix."""

from common.errors import UserError


class BufferError(UserError):  # noqa: A001 - our own, distinct from the builtin
    """Bad store path, schema mismatch, corrupt row, full disk...; shown without a traceback."""


class RecordRejected(BufferError):
    """A record the writer refused (bad dtype, shape or values): nothing of it was stored and
    the coordinator counted it under its scene and `reason` (a `common.record.record_problem` reason)."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason
