"""The buffer's user-facing errors: one line naming the store and the fix."""


class BufferError(RuntimeError):  # noqa: A001 - our own, distinct from the builtin
    """Bad store path, schema mismatch, corrupt row, full disk...; shown without a traceback."""
