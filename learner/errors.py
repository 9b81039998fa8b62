"""The learner's user-facing error: one line naming the thing and the fix."""


class LearnerError(RuntimeError):
    """Bad checkpoint, dataset, model preset or training input; shown without a traceback."""
