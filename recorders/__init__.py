"""Recorders: where the pipeline's intermediates go (Rerun, or nowhere)."""

from recorders.base import NullRecorder, Recorder

__all__ = ["NullRecorder", "Recorder"]
