"""Semantic merges in the recording: merge-state colours every `merge_every`-th step, each merged pair
highlighted (orange = kept, cyan = merged in), its centroid line labelled with the log line."""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from recorders.colors import palette, rgba32
from recorders.rerun import paths as P
from recorders.rerun.replay import HIGHLIGHT, MergeReplay
from recorders.rerun.scene import boxes3d, layer
from recorders.rerun.tables import merge_text
from search3d_rec.scan import Mesh

MAX_PAIR_POINTS = 300  # points per side of a merge highlight


class MergeLogging:
    """Mixin of RerunRecorder: everything on the `merge_step` timeline (needs `rec`, `_at`, `rotation`)."""

    rec: rr.RecordingStream
    merge_every: int
    rotation: np.ndarray

    def _init_merges(self) -> None:
        self._replay: MergeReplay | None = None
        self._replay_logged = -1  # merge count of the last logged segment colours
        self._last_merge_step: int | None = None
        self._merge_lines: list[np.ndarray] = []
        self._merge_objects: list[int] = []

    def _at(self, **times: int) -> None:  # provided by the recorder
        raise NotImplementedError

    def _after_merging(self) -> int:
        return 0 if self._last_merge_step is None else self._last_merge_step + 1

    def _log_segment_colors(self, highlight: bool = True) -> None:
        colors = self._replay.vertex_colors(highlight=False, dimmed=highlight)
        self.rec.log(P.SCENE, layer(P.SEGMENTS_LAYER, rgba32(colors)))
        self._replay_logged = self._replay.steps

    def _flush_replay(self) -> None:
        """Log the last merge state when `merge_every` skipped it."""
        if (
            self._replay is not None
            and self._replay_logged != self._replay.steps
            and self._last_merge_step is not None
        ):
            self._at(stage=5, merge_step=self._last_merge_step)
            self._log_segment_colors()

    def _log_merge(self, step: int, record: Any, mesh: Mesh, segment_ids: np.ndarray) -> None:
        self._at(stage=5, merge_step=step)
        if self._replay is None:  # no on_segments before merging: the first state seen is the base
            self._replay = MergeReplay(segment_ids, None)
        self._replay.merge(int(record.a), int(record.b), int(record.object_id))
        if (self._replay.steps - 1) % self.merge_every == 0:
            self._log_segment_colors()  # the state after this merge; the pair itself is highlighted below
        self._last_merge_step = int(step)
        text = merge_text(step, record)
        self.rec.log(P.MERGE_LOG, rr.TextLog(text))
        line = np.stack([record.centroid_a, record.centroid_b]).astype(np.float32)
        self._merge_lines.append(line)
        self._merge_objects.append(int(record.object_id))
        colors = palette(max(self._merge_objects) + 1)[self._merge_objects]
        self.rec.log(P.MERGE_LINES, rr.LineStrips3D(np.stack(self._merge_lines), colors=colors, radii=0.004))
        self.rec.log(
            P.MERGE_CURRENT,
            rr.LineStrips3D([line], colors=[255, 255, 255], radii=-2.5, labels=[text], show_labels=True),
        )
        self._log_pair(mesh, step)

    def _log_pair(self, mesh: Mesh, step: int) -> None:
        """The two sides of the merge as bright points and labelled boxes (a orange = kept, b cyan)."""
        rng = np.random.default_rng(step)
        sides_members = [self._replay.vertices_of(side) for side in self._replay.last]
        points, colors = [], []
        for k, members in enumerate(sides_members):
            if len(members) > MAX_PAIR_POINTS:
                members = rng.choice(members, MAX_PAIR_POINTS, replace=False)
            points.append(mesh.vertices[members])
            colors.append(np.tile(HIGHLIGHT[k], (len(members), 1)))
        # negative radii are screen-space points: the pair stays visible however far the eye is
        self.rec.log(
            P.MERGE_PAIR, rr.Points3D(np.concatenate(points), colors=np.concatenate(colors), radii=-5.0)
        )
        pair = np.concatenate(sides_members)
        side_of = np.repeat(np.arange(len(sides_members)), [len(m) for m in sides_members])
        sides, boxes = boxes3d(mesh.vertices[pair], side_of, self.rotation, colors=HIGHLIGHT, radii=-3.0)
        if len(sides) == 2:
            self.rec.log(f"{P.MERGE_PAIR}/boxes", boxes)
        else:
            self.rec.log(f"{P.MERGE_PAIR}/boxes", rr.Clear(recursive=False))
