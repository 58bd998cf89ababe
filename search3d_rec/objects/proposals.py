"""The result every object backend returns: sorted, non-overlapping vertex-index masks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ObjectProposals:
    """Object masks as sorted vertex indices (non-overlapping), optional confidences, and their origin."""

    masks: list[np.ndarray]
    scores: np.ndarray | None
    backend: str

    def __len__(self) -> int:
        return len(self.masks)

    def labels(self, num_vertices: int) -> np.ndarray:
        """Per-vertex object id (−1 where no object)."""
        out = np.full(num_vertices, -1, dtype=np.int32)
        for i, m in enumerate(self.masks):
            out[m] = i
        return out
