"""What an MCAP log holds and what the loader would choose from it (`search3d-rec inspect`)."""

from __future__ import annotations

import os

from loaders.mcap.index import index_for
from loaders.robotlog.describe import describe_log


def describe_mcap(path: str | os.PathLike, **options) -> dict:
    """Topics (type, count, rate, encoding, frame), TF frames, damage, and what auto-detection chose."""
    return describe_log(index_for(path), path, **options)
