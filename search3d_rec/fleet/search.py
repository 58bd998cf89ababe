"""Hierarchical search across recordings: the per-scene scoring of `search3d_rec.retrieval`, over an index.

Scores are exactly those of `query` on one scene (object cosine; segment ½(object + segment cosine),
max, or the segment's own, by `mode`; unseen items −1), computed by the same `SearchIndex`. What differs
is which rows are scored:

* a table below the index's `exact_below` rows: all of them (exact, like `query`). Tables whose float32
  features fit `EXACT_CACHE_BYTES` are kept in memory between queries; larger ones (an index searched
  exactly on purpose) are streamed from disk in `STREAM_BYTES` chunks, keeping only the object cosines
  and each chunk's best rows, so the memory stays bounded however many rows are scored;
* a larger table: the candidates its IVF-PQ index proposes for the very score being ranked (top × refine
  rows, plus rows appended after the ANN was last extended), reranked exactly from the float16 features.
  For `mode="max"` the candidates are the best segments by their own cosine together with the segments of
  the best objects: a segment in the top-N by max(a, b) is in the top-N by a or by b.

Ranking ties go to the lower row (older recording first, then lower id), as in `query`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from search3d_rec.arrays import single_blas_thread
from search3d_rec.errors import InputError
from search3d_rec.fleet import ann
from search3d_rec.fleet.store import FleetIndex
from search3d_rec.retrieval import (
    MODES,
    TARGETS,
    ZERO_FEATURE_SCORE,
    Hit,
    SearchIndex,
    auto_level,
    hit_label,
    normalize,
    top_indices,
)

EXACT_CACHE_BYTES = 256 * 2**20  # float32 features up to this are kept in memory for exact searches
STREAM_BYTES = 32 * 2**20  # float32 features scored at a time when an exact search streams the tables


@dataclass
class FleetHit:
    rank: int  # 0-based
    kind: str  # "object" | "segment"
    recording: str
    scene: str  # the scene file it came from
    id: int  # object or segment id in that scene
    object_id: int
    score: float
    box: list[float]  # min xyz, max xyz (metres, the scene's frame)
    view_frame: int  # input frame index of the best view (-1: unknown)
    view_time: int  # its sensor timestamp, ns (-1: unknown)


@dataclass
class FleetResult:
    query: str
    target: str
    hits: list[FleetHit]
    exact: bool  # every row was scored (no ANN involved)


class FleetSearcher:
    """Queries against an opened index; encodes texts with the index's encoder when given texts."""

    def __init__(self, index: FleetIndex, encoder=None, mode: str = "avg") -> None:
        if mode not in MODES:
            raise InputError(f"unknown hierarchical score mode {mode!r}; use avg, max or segment")
        if encoder is not None and (encoder.name != index.encoder_name or int(encoder.dim) != index.dim):
            raise InputError(
                f"{index.folder}: index built with {index.encoder_name} (dim {index.dim}) but the query encoder "
                f"is {encoder.name} (dim {encoder.dim}); search with --encoder {index.encoder_name}"
            )
        self.index = index
        self.encoder = encoder
        self.mode = mode
        self._full: dict[str, SearchIndex] = {}

    def search(self, queries: Sequence[str], level: str = "auto", top: int = 10) -> list[FleetResult]:
        """Encode the texts with the index's encoder, then `search_embeddings`."""
        if self.encoder is None:
            raise InputError("no text encoder given; pass one or use search_embeddings")
        queries = list(queries)
        for q in queries:
            if not isinstance(q, str) or not q.strip():
                raise InputError(f"empty query {q!r}; pass some text, e.g. --query 'wooden chair'")
            self.encoder.check_query(q)
        text = np.asarray(self.encoder.encode_texts(queries), np.float32)
        return self.search_embeddings(text, queries, level, top)

    def search_embeddings(
        self, text: np.ndarray, queries: Sequence[str], level: str = "auto", top: int = 10
    ) -> list[FleetResult]:
        """Rank rows of every recording for each (Q, D) text embedding."""
        text = np.atleast_2d(np.asarray(text, np.float32))
        if level not in TARGETS:
            raise InputError(f"unknown search level {level!r}; use one of {', '.join(TARGETS)}")
        if text.shape != (len(queries), self.index.dim):
            raise InputError(
                f"{text.shape} text embeddings for {len(queries)} queries of dim {self.index.dim}"
            )
        if not isinstance(top, int) or top < 1:
            raise InputError(f"top must be a positive number of results, got {top!r}")
        if not self.index.rows("objects"):
            return [FleetResult(q, "object", [], True) for q in queries]
        text = normalize(text)[0]
        # One query is a matrix-vector product: BLAS threads only add hand-over (20x slower at 10k rows).
        with single_blas_thread():
            return [self._one(text[i : i + 1], q, self._target(q, level), top) for i, q in enumerate(queries)]

    def _target(self, query: str, level: str) -> str:
        has_segments = self.index.rows("segments") > 0
        if level == "segment" and not has_segments:
            raise InputError("the index has no segment features; search with --level object")
        if level == "auto":
            return auto_level(query) if has_segments else "object"
        return level

    def _one(self, t: np.ndarray, query: str, target: str, top: int) -> FleetResult:
        n_obj, n_seg = self.index.rows("objects"), self.index.rows("segments")
        aug = np.concatenate([t, np.ones((1, 1), np.float32)], axis=1)
        if target == "object":
            if self.index.ann("objects") is None:  # exact: every object (segments are not loaded)
                hits = self._exact_hits(t, query, "object", top)
                return FleetResult(query, target, self._hits(hits, np.arange(n_obj), None), True)
            obj_rows = self._candidates("objects", aug, top)
            res = self._sub_index(obj_rows, None).search(t, [query], "object", self.mode, top)[0]
            return FleetResult(query, target, self._hits(res.hits, obj_rows, None), False)
        seg_table = "segments_avg" if self.mode == "avg" else "segments"
        if self.index.ann(seg_table) is None:  # exact: the segment table is small, so is the object table
            hits = self._exact_hits(t, query, "segment", top)
            return FleetResult(query, target, self._hits(hits, np.arange(n_obj), np.arange(n_seg)), True)
        seg_rows = self._candidates(seg_table, aug, top)
        if self.mode == "max":  # + the segments of the best objects (see module doc)
            if self.index.ann("objects") is not None:
                best_objects = self._candidates("objects", aug, top)
            else:
                best = self._exact_hits(t, query, "object", top)
                best_objects = np.asarray([h.id for h in best], np.int64)
            parents = self.index.parent_rows()
            seg_rows = np.union1d(seg_rows, np.flatnonzero(np.isin(parents, best_objects)))
        parent = self.index.parent_rows()[seg_rows]  # a small column kept in memory: no read per row
        obj_rows = np.unique(parent)
        sub = self._sub_index(obj_rows, seg_rows, np.searchsorted(obj_rows, parent))
        res = sub.search(t, [query], "segment", self.mode, top)[0]
        return FleetResult(query, target, self._hits(res.hits, obj_rows, seg_rows), False)

    def _candidates(self, table: str, aug: np.ndarray, top: int) -> np.ndarray:
        """Sorted candidate rows of a table: the ANN's top × refine, plus rows the ANN does not hold yet."""
        entry = self.index.ann_entry(table)
        found = ann.candidates(self.index.ann(table), aug, top * int(entry["refine"]), int(entry["nprobe"]))
        base = "objects" if table == "objects" else "segments"
        tail = np.arange(int(entry["rows"]), self.index.rows(base))
        return np.union1d(found, tail).astype(np.int64)

    def _sub_index(self, obj_rows: np.ndarray, seg_rows: np.ndarray | None, seg_object=None) -> SearchIndex:
        """A `SearchIndex` over the given rows, read from disk with positioned reads (only those rows)."""
        obj, obj_valid = normalize(self._features("objects", obj_rows))
        seg = seg_valid = None
        if seg_rows is not None:
            seg, seg_valid = normalize(self._features("segments", seg_rows))
            seg = np.ascontiguousarray(seg.T)
        else:
            seg_object = np.zeros(0, np.intp)
        return SearchIndex(
            np.ascontiguousarray(obj.T), obj_valid, seg, seg_valid, np.asarray(seg_object, np.intp)
        )

    def _features(self, table: str, rows: np.ndarray) -> np.ndarray:
        """float32 features of sorted `rows`; all of a table is read as ranges (no row gather)."""
        n = self.index.rows(table)
        if len(rows) == n and (n == 0 or (rows[0] == 0 and rows[-1] == n - 1)):
            parts = [self.index.read_range(table, ".f16", a, a + 65_536) for a in range(0, n, 65_536)]
            return np.concatenate(
                [np.zeros((0, self.index.dim), np.float32)] + [np.asarray(p, np.float32) for p in parts]
            )
        return np.asarray(self.index.feature_rows(table, rows), np.float32)

    def _exact_hits(self, t: np.ndarray, query: str, target: str, top: int) -> list[Hit]:
        """Every object (and segment) scored: from memory when the tables are small, else streamed."""
        rows = self.index.rows("objects") + (self.index.rows("segments") if target == "segment" else 0)
        if rows * self.index.dim * 4 <= EXACT_CACHE_BYTES:
            tables = "object" if target == "object" else "both"
            return self._exact(tables).search(t, [query], target, self.mode, top)[0].hits
        return self._streamed_hits(t, query, target, top)

    def _chunk_cosines(self, table: str, t: np.ndarray):
        """(start, cosines) per chunk of a table: f·t / |f| (no normalised copy of the chunk: that copy
        cost 4x the product), zero features ZERO_FEATURE_SCORE as in `SearchIndex`."""
        step = max(1, STREAM_BYTES // (4 * self.index.dim))
        for a in range(0, self.index.rows(table), step):
            feats = self.index.read_range(table, ".f16", a, a + step).astype(np.float32)
            norms = np.sqrt(np.einsum("ij,ij->i", feats, feats))
            if not np.isfinite(norms).all():
                raise InputError(f"{self.index.folder}: {table} features contain NaN/inf; rebuild the index")
            valid = norms > 0
            cos = feats @ t[0]
            cos[valid] /= norms[valid]
            cos[~valid] = ZERO_FEATURE_SCORE
            yield a, cos

    def _streamed_hits(self, t: np.ndarray, query: str, target: str, top: int) -> list[Hit]:
        """Exact hits with bounded memory: the object cosines (4 bytes an object) and, per segment chunk,
        its `top` best rows; the best of those are the best overall (same scores, same tie rule)."""
        obj = np.concatenate(
            [np.zeros(0, np.float32)] + [cos for _, cos in self._chunk_cosines("objects", t)]
        )
        if target == "object":
            best = top_indices(obj, top)
            return [
                Hit(r, "object", int(k), int(k), float(obj[k]), hit_label(query, float(obj[k])))
                for r, k in enumerate(best.tolist())
            ]
        parents = self.index.parent_rows()
        ids, scores = [np.zeros(0, np.int64)], [np.zeros(0, np.float32)]
        for a, cos in self._chunk_cosines("segments", t):
            parent = obj[parents[a : a + len(cos)]]
            if self.mode == "avg":
                chunk = (parent + cos) * np.float32(0.5)
            elif self.mode == "max":
                chunk = np.maximum(parent, cos)
            else:
                chunk = cos
            keep = top_indices(chunk, top)  # by score, then row: concatenated, ties stay in row order
            ids.append(keep + a)
            scores.append(chunk[keep])
        ids, scores = np.concatenate(ids), np.concatenate(scores)
        best = top_indices(scores, top)
        return [
            Hit(
                r,
                "segment",
                int(ids[k]),
                int(parents[ids[k]]),
                float(scores[k]),
                hit_label(query, float(scores[k])),
            )
            for r, k in enumerate(best.tolist())
        ]

    def _exact(self, tables: str) -> SearchIndex:
        """Every object ("object") or every object and segment ("both"), prepared once."""
        if tables not in self._full:
            seg_rows = parents = None
            if tables == "both":
                seg_rows = np.arange(self.index.rows("segments"))
                parents = self.index.parent_rows()
            self._full[tables] = self._sub_index(np.arange(self.index.rows("objects")), seg_rows, parents)
        return self._full[tables]

    def _hits(self, hits, obj_rows: np.ndarray, seg_rows: np.ndarray | None) -> list[FleetHit]:
        out = []
        recordings = self.index.recordings
        is_object = [h.kind == "object" for h in hits]
        objects = iter(self.index.meta_rows("objects", [obj_rows[h.id] for h in hits if h.kind == "object"]))
        segments = iter(
            self.index.meta_rows("segments", [seg_rows[h.id] for h in hits if h.kind != "object"])
        )
        for h, obj in zip(hits, is_object, strict=True):
            m = next(objects) if obj else next(segments)
            item = int(m["object"] if h.kind == "object" else m["segment"])
            if not 0 <= int(m["recording"]) < len(recordings):
                raise InputError(
                    f"{self.index.folder}: the index's {'objects' if obj else 'segments'}.meta is damaged "
                    "(a row names a recording the manifest does not hold); rebuild it with `index build`"
                )
            rec = recordings[int(m["recording"])]
            out.append(
                FleetHit(
                    h.rank,
                    h.kind,
                    rec["name"],
                    rec["scene"],
                    item,
                    int(m["object"]),
                    float(h.score),
                    [round(float(x), 4) for x in m["box"]],
                    int(m["view_frame"]),
                    int(m["view_time"]),
                )
            )
        return out
