"""sovkit: record vehicle drives from real sensors and turn them into visual-tactile datasets."""

__version__ = "0.1.0"

__all__ = ["__version__"]
