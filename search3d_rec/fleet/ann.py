"""Approximate candidates for the hierarchical scores: FAISS IVF-PQ over augmented vectors, reranked exactly.

Every score the search uses is an inner product of the query [t, 1] with a stored vector [v, c]:

* object / segment cosine:  v = f (unit), c = 0; an unseen item (zero feature) has v = 0, c = −1, so it
  scores `ZERO_FEATURE_SCORE` exactly as in `search3d_rec.retrieval`;
* segment "avg" score ½(cos(t, f_obj) + cos(t, f_seg)):  v = ½(f_obj + f_seg), c = 0 — the same rule per
  term (a zero term contributes −½ to c).

So one IVF-PQ index per table ("objects", "segments", "segments_avg") proposes candidates with the exact
score's geometry; the caller reranks them with the float16 features from disk. Vectors are zero-padded
to a multiple of `SUB_DIM` so that each PQ sub-quantizer sees `SUB_DIM` dimensions. The PQ codes (about
D/8 bytes a row) are what stays in memory; the features stay on disk.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

SUB_DIM = 8  # dimensions per PQ sub-quantizer (8 bits each)
TRAIN_ROWS = 32_768  # rows sampled to train the coarse and product quantizers
KMEANS_ITERATIONS = 10
CHUNK = 16_384  # rows converted and added at a time (bounds the build's memory: ~80 MB at 1152-d)
SEED = 0

Chunks = Callable[[int, int], np.ndarray]  # (start, stop) -> (n, D+1) or padded float32 augmented rows


def padded_dim(dim: int) -> int:
    return int(math.ceil((dim + 1) / SUB_DIM) * SUB_DIM)


def pad(rows: np.ndarray, dim: int) -> np.ndarray:
    """(n, D+1) augmented rows → (n, padded_dim(D)) contiguous float32 (rows already padded pass as they are)."""
    if rows.shape[1] == padded_dim(dim) and rows.dtype == np.float32 and rows.flags.c_contiguous:
        return rows
    out = np.zeros((rows.shape[0], padded_dim(dim)), np.float32)
    out[:, : rows.shape[1]] = rows
    return out


MIN_ROWS_PER_LIST = 39  # FAISS's k-means asks for at least 39 training rows per centroid
MAX_NLIST = 4096  # the build assigns every row to a list by brute force: rows × lists × D multiply-adds


def default_nlist(rows: int) -> int:
    """Inverted lists: about 4·√rows as a power of two (clamped to 16..`MAX_NLIST`).

    Fewer, larger lists (√rows, the earlier rule) mix many feature clusters in one list, so a cluster's
    members scatter over lists the probe does not reach: on the benchmark's 625 000 objects (6 250
    classes) probing 32 of 1 024 lists found 0.81 of the exact top 10, 32 of 4 096 found 0.985, and in
    less time (fewer codes per list)."""
    by_size = 2 ** round(math.log2(max(4 * math.sqrt(rows), 1)))
    trainable = 2 ** int(math.log2(max(rows // MIN_ROWS_PER_LIST, 1)))  # k-means needs rows for every list
    return int(np.clip(min(by_size, trainable), 16, MAX_NLIST))


def needs_retraining(trained_rows: int, nlist: int, rows: int) -> bool:
    """An index trained on far fewer rows than it now holds has too few lists for its size: retrain it
    (from scratch, same rule) once the table has grown 4× and the rule gives more lists."""
    return rows >= 4 * max(trained_rows, 1) and default_nlist(rows) > nlist


@dataclass
class AnnParams:
    nlist: int
    nprobe: int
    refine: int  # candidates reranked exactly = top × refine

    def as_dict(self) -> dict:
        return {"nlist": self.nlist, "nprobe": self.nprobe, "refine": self.refine}


def _chunks(start: int, stop: int) -> Iterator[tuple[int, int]]:
    for a in range(start, stop, CHUNK):
        yield a, min(a + CHUNK, stop)


def train(rows: int, dim: int, get: Chunks, nlist: int):
    """An empty trained IVF-PQ index (inner product) from a seeded sample of `rows` augmented rows."""
    import faiss

    dp = padded_dim(dim)
    rng = np.random.default_rng(SEED)
    take = np.sort(
        rng.choice(rows, size=min(rows, max(TRAIN_ROWS, MIN_ROWS_PER_LIST * nlist)), replace=False)
    )
    sample = _gather(get, take, dim)
    quantizer = faiss.IndexFlatIP(dp)
    index = faiss.IndexIVFPQ(quantizer, dp, nlist, dp // SUB_DIM, 8, faiss.METRIC_INNER_PRODUCT)
    index.cp.seed = index.pq.cp.seed = SEED
    index.cp.niter = index.pq.cp.niter = KMEANS_ITERATIONS
    index.train(sample)
    return index


def _gather(get: Chunks, take: np.ndarray, dim: int) -> np.ndarray:
    """Sampled rows, read chunk by chunk (never the whole table at once)."""
    parts = []
    for a, b in _chunks(0, int(take[-1]) + 1):
        sel = take[(take >= a) & (take < b)]
        if sel.size:
            parts.append(pad(get(a, b)[sel - a], dim))
    return np.concatenate(parts)


def add(index, start: int, stop: int, dim: int, get: Chunks) -> None:
    """Append rows start..stop (their ids are their row numbers: the index must hold exactly `start`)."""
    if index.ntotal != start:
        raise ValueError(f"ANN index holds {index.ntotal} rows, cannot append from row {start}")
    for a, b in _chunks(start, stop):
        index.add(pad(get(a, b), dim))


MIN_SCANNED = 16_384  # codes a search scans at least: small indexes are probed (almost) exhaustively


def probes(nprobe: int, nlist: int, rows: int) -> int:
    """Lists to probe: the configured `nprobe`, raised so that at least `MIN_SCANNED` codes are scanned.

    Scanning a few thousand PQ codes costs well under a millisecond, while on a small index (few rows per
    list) 32 lists are a thin slice of the table; fixed-nprobe recall there depends on how well the lists
    happen to match the features' clusters."""
    per_list = max(rows / max(nlist, 1), 1.0)
    return int(min(nlist, max(nprobe, math.ceil(MIN_SCANNED / per_list))))


def candidates(index, query: np.ndarray, k: int, nprobe: int) -> np.ndarray:
    """Row numbers of the (approximately) `k` best rows for one augmented query (1, D+1); `nprobe` is
    raised by `probes` for the index's size."""
    import faiss

    index.nprobe = probes(nprobe, index.nlist, index.ntotal)
    dim = query.shape[1] - 1
    threads = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)  # one query: waking a second thread costs more than it saves
    try:
        _, ids = index.search(pad(query, dim), k)
    finally:
        faiss.omp_set_num_threads(threads)
    ids = ids[0]
    return ids[ids >= 0]


def write(index, path: str) -> None:
    import faiss

    faiss.write_index(index, path)


def read(path: str):
    import faiss

    return faiss.read_index(path)


def read_from(file) -> object:
    """An index from an open binary file (a reader keeps the file its manifest named, see store.py)."""
    import faiss

    return faiss.read_index(faiss.PyCallbackIOReader(file.read))
