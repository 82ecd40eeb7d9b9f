"""Errors a stage reports to the user as one clear line (no traceback)."""


class StageError(RuntimeError):
    """A stage cannot go on: a missing or malformed input, a bad checkpoint, a NaN loss."""
