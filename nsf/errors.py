"""Errors of the `nsf` composition layer (the job wiring): one line naming the thing and the fix."""

from common.errors import UserError


class JobError(UserError):
    """A job cannot start or be reached (no cluster, no running job, a scene that cannot be
    prepared...); the CLI prints the message as one line and exits 2."""


class OutputError(UserError):
    """An output path a command cannot write (a folder where a file goes, a file where a folder
    goes or above it); raised before the command's work, the CLI prints it as one line."""
