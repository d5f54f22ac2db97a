"""The trainer's errors (SovError: the CLI prints one line and exits 1)."""

from sovkit.errors import SovError


class TrainingError(SovError):
    """Training cannot go on: a non-finite loss (stage and step named), a missing stage, bad data."""


class CheckpointError(SovError):
    """A checkpoint or run directory is missing, damaged or belongs to another dataset/config."""


class EvaluationError(SovError):
    """Samples or runs cannot be scored: a missing or mismatched samples folder, no pairs to score."""
