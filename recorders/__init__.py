"""Recorders: where the pipeline's intermediates go. The protocol lives in the core (`search3d_rec.recorder`)."""

from search3d_rec.recorder import NullRecorder, Recorder

__all__ = ["NullRecorder", "Recorder"]
