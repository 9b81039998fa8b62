"""The one base class of every user-facing error: its message is one line naming the thing and
the fix. The CLI catches it and prints the message without a traceback (exit 2); each package
derives its own (BufferError, FactoryError, LearnerError, ConfigError, JobError)."""


class UserError(RuntimeError):
    """Bad input or state a user can fix; the message says what and how."""
