"""The learner's user-facing error: one line naming the thing and the fix."""

from common.errors import UserError


class LearnerError(UserError):
    """Bad checkpoint, dataset, model preset or training input; shown without a traceback."""
