"""Hierarchical open-vocabulary search (paper step ⑥, §6.2 of the reference notes).

For a text embedding t (all vectors L2-normalised):

* object score   cos(t, f_obj)
* segment score  ½ · (cos(t, f_obj(parent)) + cos(t, f_seg))      mode="avg" (the paper's default)
                 max(cos(t, f_obj(parent)), cos(t, f_seg))         mode="max" (the ablation variant)

A zero feature (an object or segment never seen in any frame) scores `ZERO_FEATURE_SCORE` = -1, the
lowest cosine, so unseen items rank last rather than beating real but negative SigLIP cosines.

Target level per query: "object", "segment", or "auto". "auto" asks `auto_level` (or a caller's
classifier): a query that names a part *of* something ("seat of the chair", "door of the cabinet") or an
attribute ("wooden", "black leather") is a segment query, any other ("chair") an object query; without
segment features it is always object. Many queries run as one matrix product per level. Ranking ties go to the lower id.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from search3d_rec.arrays import normalize_rows, single_blas_thread
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy

ZERO_FEATURE_SCORE = -1.0
TARGETS = ("auto", "object", "segment")
MODES = ("avg", "max", "segment")

Classifier = Callable[[str], str]


@dataclass
class Hit:
    """One ranked answer: an object or a segment, its owning object and its score."""

    rank: int  # 0-based
    kind: str  # "object" | "segment"
    id: int  # object id or segment id
    object_id: int
    score: float
    label: str  # display text, e.g. "seat of the chair · 0.41"


@dataclass
class QueryResult:
    """The answer to one query: ranked hits and the scores of every object and segment."""

    query: str
    target: str  # "object" | "segment"
    object_scores: np.ndarray  # (M,) float32 cos(t, f_obj)
    segment_scores: np.ndarray | None  # (S,) float32 hierarchical score; None for object-level queries
    hits: list[Hit]  # best first, top N


def normalize(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows scaled to unit length as contiguous float32, mask of the non-zero rows)."""
    x = np.asarray(x, dtype=np.float32)
    if not np.isfinite(x).all():
        raise InputError("features or query embeddings contain NaN/inf; rebuild the scene or check the encoder")
    out = normalize_rows(x)
    return out, out.any(axis=-1)


# Attribute words (materials, finishes, colours): such queries describe parts as much as objects, so
# `auto` answers them with segments, like part queries. Segments are scored with the paper's mean of object
# and segment cosines for every query: the segment cosine alone ranked materials no better (precision@10
# over 5 held-out rooms: 0.613 vs 0.610).
ATTRIBUTE_WORDS = frozenset(
    "wooden wood metal metallic steel iron aluminium aluminum chrome brass leather fabric cloth cotton wool "
    "woolen velvet linen plastic glass marble stone ceramic porcelain concrete paper cardboard rubber "
    "wicker rattan plaster painted shiny glossy matte red orange yellow green blue purple violet pink "
    "brown beige black white gray grey silver gold golden dark light".split()
)


def auto_level(query: str) -> str:
    """"segment" for queries naming a part of something ("X of (the) Y") or an attribute ("wooden"),
    else "object"."""
    words = set(re.findall(r"[a-z]+", query.lower()))
    return "segment" if "of" in words or words & ATTRIBUTE_WORDS else "object"


# Products up to this many multiply-adds (a query against 10k × 1152 features is 11.5M) run on one BLAS
# thread: a second thread has nothing to gain there, and on a busy machine waiting for it to be scheduled
# turned a 0.2 ms product into ~30 ms (examples/bench_search_overhead.py).
SMALL_PRODUCT = 1 << 25


def top_indices(scores: np.ndarray, top: int) -> np.ndarray:
    """Indices of the `top` highest scores, best first; equal scores by ascending index."""
    n = scores.shape[0]
    if top >= n:
        cand = np.arange(n)
    else:
        kth = np.partition(scores, n - top)[n - top]  # the top-th largest value
        cand = np.flatnonzero(scores >= kth)  # all ties at the boundary, so the tie rule holds
    order = np.lexsort((cand, -scores[cand]))
    return cand[order[:top]]


def hit_label(query: str, score: float) -> str:
    return f"{query} · {score:.2f}"


@dataclass
class SearchIndex:
    """Normalised feature matrices of a hierarchy, prepared once for many searches.

    Features are kept transposed, (D, K) contiguous: the product with one query then streams the matrix
    in memory order, which is what bounds the latency for a large scene.
    """

    object_matrix: np.ndarray  # (D, M) float32 unit columns (zero columns: unseen)
    object_valid: np.ndarray  # (M,) bool
    segment_matrix: np.ndarray | None  # (D, S)
    segment_valid: np.ndarray | None  # (S,)
    segment_object: np.ndarray  # (S,) int

    @classmethod
    def from_hierarchy(cls, h: Hierarchy) -> SearchIndex:
        if h.object_features is None:
            raise InputError("the scene has no object features; build it with features before searching")
        if h.object_features.ndim != 2 or h.object_features.shape[0] != h.num_objects:
            raise InputError(
                f"object features {h.object_features.shape} do not match {h.num_objects} objects; rebuild the scene"
            )
        obj, obj_valid = normalize(h.object_features)
        seg = seg_valid = None
        if h.segment_features is not None:
            if h.segment_features.shape != (h.num_segments, obj.shape[1]):
                raise InputError(
                    f"segment features {h.segment_features.shape} do not match {h.num_segments} segments of "
                    f"dim {obj.shape[1]}; rebuild the scene"
                )
            seg, seg_valid = normalize(h.segment_features)
            seg = np.ascontiguousarray(seg.T)
        return cls(np.ascontiguousarray(obj.T), obj_valid, seg, seg_valid, np.asarray(h.segment_object, dtype=np.intp))

    @property
    def dim(self) -> int:
        return int(self.object_matrix.shape[0])

    def cosines(self, text: np.ndarray, matrix: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """(Q, K) cosines against a (D, K) matrix; columns of zero features get ZERO_FEATURE_SCORE.

        A product of a few queries runs on one BLAS thread (`single_blas_thread`)."""
        if text.shape[0] * matrix.size <= SMALL_PRODUCT:
            with single_blas_thread():
                scores = text @ matrix
        else:
            scores = text @ matrix
        if not valid.all():
            scores[:, ~valid] = ZERO_FEATURE_SCORE
        return scores

    def resolve(self, query: str, target: str, classify: Classifier | None) -> str:
        if target == "auto":
            if self.segment_matrix is None:
                return "object"
            target = (classify or auto_level)(query)
            if target not in ("object", "segment"):
                raise InputError(f"query classifier returned {target!r} for {query!r}; expected object or segment")
        if target == "segment" and self.segment_matrix is None:
            raise InputError("the scene has no segment features; search with --level object")
        return target

    def search(
        self,
        text_embeddings: np.ndarray,
        queries: Sequence[str],
        target: str = "auto",
        mode: str = "avg",
        top: int = 10,
        classify: Classifier | None = None,
    ) -> list[QueryResult]:
        """Score every query against both levels; see the module docstring."""
        text = _check_args(text_embeddings, queries, target, mode, top, self.dim)
        targets = [self.resolve(q, target, classify) for q in queries]
        obj_scores = self.cosines(text, self.object_matrix, self.object_valid)  # (Q, M)
        seg_scores = None
        rows = [i for i, t in enumerate(targets) if t == "segment"]
        if rows:
            every = len(rows) == len(queries)
            sub_text, sub_obj = (text, obj_scores) if every else (text[rows], obj_scores[rows])
            seg_cos = self.cosines(sub_text, self.segment_matrix, self.segment_valid)  # (Q', S)
            if mode == "avg":
                seg_scores = (sub_obj[:, self.segment_object] + seg_cos) * np.float32(0.5)
            elif mode == "max":
                seg_scores = np.maximum(sub_obj[:, self.segment_object], seg_cos)
            else:  # "segment": the segment's own cosine (the paper's segments-only ablation)
                seg_scores = seg_cos
        results = []
        seg_row = {r: k for k, r in enumerate(rows)}
        for i, (q, t) in enumerate(zip(queries, targets, strict=True)):
            s = seg_scores[seg_row[i]] if t == "segment" else None
            results.append(QueryResult(q, t, obj_scores[i], s, self._hits(q, t, obj_scores[i], s, top)))
        return results

    def _hits(self, query: str, target: str, obj: np.ndarray, seg: np.ndarray | None, top: int) -> list[Hit]:
        scores = obj if target == "object" else seg
        hits = []
        for rank, k in enumerate(top_indices(scores, top).tolist()):
            owner = k if target == "object" else int(self.segment_object[k])
            score = float(scores[k])
            hits.append(Hit(rank, target, k, owner, score, hit_label(query, score)))
        return hits


def _check_args(text, queries, target, mode, top, dim) -> np.ndarray:
    text = np.atleast_2d(np.asarray(text, dtype=np.float32))
    if target not in TARGETS:
        raise InputError(f"unknown search level {target!r}; use one of {', '.join(TARGETS)}")
    if mode not in MODES:
        raise InputError(f"unknown hierarchical score mode {mode!r}; use avg, max or segment")
    if not isinstance(top, int | np.integer) or top < 1:
        raise InputError(f"top must be a positive number of results, got {top!r}")
    if text.shape[0] != len(queries):
        raise InputError(f"{text.shape[0]} text embeddings for {len(queries)} queries; pass one per query")
    if text.shape[1] != dim:
        raise InputError(
            f"query embeddings have dim {text.shape[1]} but the scene's features have dim {dim}; "
            "query with the encoder the scene was built with"
        )
    return normalize(text)[0]


def search(
    hierarchy: Hierarchy,
    text_embeddings: np.ndarray,
    queries: Sequence[str],
    target: str = "auto",
    mode: str = "avg",
    top: int = 10,
    classify: Classifier | None = None,
) -> list[QueryResult]:
    """Search a hierarchy with pre-computed text embeddings (Q, D), one result per query."""
    return SearchIndex.from_hierarchy(hierarchy).search(text_embeddings, queries, target, mode, top, classify)


class Searcher:
    """Text queries against one hierarchy: encodes each distinct text once and reuses the prepared index."""

    def __init__(self, hierarchy: Hierarchy, encoder, mode: str = "avg", top: int = 10) -> None:
        self.index = SearchIndex.from_hierarchy(hierarchy)
        if int(encoder.dim) != self.index.dim:
            raise InputError(
                f"encoder {encoder.name} has dim {encoder.dim} but the scene's features have dim "
                f"{self.index.dim}; query with the encoder the scene was built with"
            )
        self.encoder = encoder
        self.mode = mode
        self.top = top
        self._cache: dict[str, np.ndarray] = {}

    def embed(self, queries: Sequence[str]) -> np.ndarray:
        """(Q, D) text embeddings; only texts not seen before reach the encoder (in one batch)."""
        new = [q for q in dict.fromkeys(queries) if q not in self._cache]
        if new:
            check = getattr(self.encoder, "check_query", None)
            for q in new:
                if check is not None:
                    check(q)
            emb = np.asarray(self.encoder.encode_texts(new), dtype=np.float32)
            self._cache.update(zip(new, emb, strict=True))
        return np.stack([self._cache[q] for q in queries]) if queries else np.zeros((0, self.index.dim), np.float32)

    def search(
        self,
        queries: Sequence[str],
        target: str = "auto",
        top: int | None = None,
        classify: Classifier | None = None,
    ) -> list[QueryResult]:
        queries = list(queries)
        for q in queries:
            if not isinstance(q, str) or not q.strip():
                raise InputError(f"empty query {q!r}; pass some text, e.g. --query 'seat of the chair'")
        return self.index.search(self.embed(queries), queries, target, self.mode, top or self.top, classify)


def search_texts(
    hierarchy: Hierarchy, encoder, queries: Sequence[str], target: str = "auto", mode: str = "avg", top: int = 10
) -> list[QueryResult]:
    """One-shot text search (encodes the queries through `encoder`)."""
    return Searcher(hierarchy, encoder, mode=mode, top=top).search(queries, target=target)
