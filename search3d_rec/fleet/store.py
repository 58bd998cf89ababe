"""The on-disk fleet index: a folder of append-only tables plus a manifest, written so a crash loses nothing.

    manifest.json      format, version, encoder {name, dim}, recordings (name, scene, fingerprint, row
                       ranges), row counts per table, the ANN indexes and their parameters
    objects.f16        (M, D) float16 object features, raw row-major      objects.meta   (M,) OBJECT_META
    segments.f16       (S, D) float16 segment features                    segments.meta  (S,) SEGMENT_META
    <table>.<rows>.ivfpq  FAISS IVF-PQ over the first <rows> augmented rows of a table, once it has
                       `exact_below` rows (retrained with more lists when the table has grown 4×)

The manifest is the truth: it is replaced atomically last, and rows past its counts (left by an
interrupted `add`) are cut off by the next `add`. Writers hold the index's lock (`lock.py`) from reading
the manifest to replacing it, so two `add`s run one after the other; a reader opens the manifest and every
file it names through one handle on the folder, before any writer could remove them (`FleetIndex.open`),
so it sees one version of the index whole. A search reads only the rows it scores, with positioned
reads (sorted, nearby rows in one read), never a whole table and never through a memory map, so its memory
is the PQ codes plus the candidates however large the tables grow; the pages it reads stay in the kernel's
page cache, not in the process. `features`/`meta` still map whole tables for offline use (benchmarks).
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from search3d_rec import interrupts
from search3d_rec.atomic import atomic_output, temp_name
from search3d_rec.errors import InputError
from search3d_rec.fleet import ann
from search3d_rec.fleet.lock import DEFAULT_WAIT_S, LOCK_FILE, writer_lock
from search3d_rec.fleet.rows import (
    OBJECT_META,
    SEGMENT_META,
    SceneRows,
    file_fingerprint,
    recording_name,
    scene_rows,
)
from search3d_rec.scenefile import load_scene

log = logging.getLogger("search3d_rec")

FORMAT = "search3d-rec fleet index"
VERSION = 1
MANIFEST = "manifest.json"
META = {"objects": OBJECT_META, "segments": SEGMENT_META}
ANN_TABLES = {"objects": "objects", "segments": "segments", "segments_avg": "segments"}  # ANN → row table
EXACT_BELOW = 20_000  # rows: below this a table is searched exactly (README: the measured crossover)
MIN_ANN_ROWS = 2_048  # product quantizers need a few hundred training rows per 256 codes
READ_GAP = 32 * 1024  # bytes: rows nearer than this in a file are fetched with one read
RANGE_ROWS = 65_536  # rows per read when a search or the build reads a table range
OPEN_TRIES = 20  # a reader re-reads the manifest when a writer removed a file it named meanwhile


class DamagedIndex(InputError, IndexError):
    """A row that refers past its table: the index's files were damaged (one line, exit 2)."""


class FleetIndex:
    """An opened index: tables read row by row on demand, lazily loaded ANN indexes."""

    def __init__(self, folder: str | os.PathLike, manifest: dict) -> None:
        """An index over `manifest` whose files are opened by path when first read (a writer holding the
        lock); `open` gives a reader's index, every file already open."""
        self.folder = Path(folder)
        self.manifest = manifest
        self._ann: dict[str, object] = {}
        self._maps: dict[tuple, np.ndarray] = {}
        self._files: dict[str, object] = {}
        self._parents: np.ndarray | None = None

    @classmethod
    def open(cls, folder: str | os.PathLike) -> FleetIndex:
        """Open an index for reading: the manifest and every file it names are opened through one handle
        on the folder, so a concurrent `index add` (which may remove a superseded ANN file after its
        commit) or `index build` (which replaces the folder) cannot give this reader a mix of versions."""
        folder = Path(folder)
        for _ in range(OPEN_TRIES):
            dir_fd = _open_dir(folder)
            try:
                manifest = _read_manifest(folder, dir_fd)
                index = cls(folder, manifest)
                if index._open_files(dir_fd):
                    return index
                index.close()  # an ANN file went away between the manifest and its opening: read again
            finally:
                os.close(dir_fd)
        raise InputError(f"{folder}: the index kept changing while it was opened; try again")

    def _open_files(self, dir_fd: int) -> bool:
        """Open the tables and ANN files of this manifest relative to `dir_fd`; False if one is gone."""
        for table in META:
            for suffix, row_bytes in ((".f16", self.dim * 2), (".meta", META[table].itemsize)):
                name = f"{table}{suffix}"
                try:
                    fd = os.open(name, os.O_RDONLY | os.O_CLOEXEC, dir_fd=dir_fd)
                except FileNotFoundError:
                    fd = None
                except OSError as err:
                    raise InputError(f"{self.folder}: cannot read {name} ({err.strerror or err})") from None
                size = os.fstat(fd).st_size if fd is not None else 0
                if size < self.rows(table) * row_bytes:
                    if fd is not None:
                        os.close(fd)
                    raise InputError(
                        f"{self.folder}: {name} is shorter than the manifest says; rebuild the index"
                    )
                if fd is not None:
                    self._files[name] = open(fd, "rb", buffering=0)  # noqa: SIM115 (kept open)
        for table, entry in self.manifest.get("ann", {}).items():
            try:
                fd = os.open(str(entry["file"]), os.O_RDONLY | os.O_CLOEXEC, dir_fd=dir_fd)
            except FileNotFoundError:
                return False
            except (OSError, KeyError, TypeError) as err:
                raise InputError(f"{self.folder}: cannot read the ANN index of {table} ({err})") from None
            self._files[f"ann:{table}"] = open(fd, "rb")  # noqa: SIM115 (kept open)
        return True

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()

    @property
    def dim(self) -> int:
        return int(self.manifest["encoder"]["dim"])

    @property
    def encoder_name(self) -> str:
        return str(self.manifest["encoder"]["name"])

    @property
    def recordings(self) -> list[dict]:
        return self.manifest["recordings"]

    @property
    def exact_below(self) -> int:
        return int(self.manifest.get("exact_below", EXACT_BELOW))

    def rows(self, table: str) -> int:
        return int(self.manifest["rows"][table])

    def features(self, table: str) -> np.ndarray:
        """(rows, D) float16, memory-mapped, for offline use (a search reads rows with `feature_rows`)."""
        return self._mapped(table, ".f16")

    def meta(self, table: str) -> np.ndarray:
        """(rows,) metadata records, memory-mapped, for offline use (a search uses `meta_rows`)."""
        return self._mapped(table, ".meta")

    def _mapped(self, table: str, suffix: str) -> np.ndarray:
        n = self.rows(table)
        key = (table, suffix, n)  # a table only grows: the row count names its current extent
        if key not in self._maps:
            dtype, shape = (np.float16, (n, self.dim)) if suffix == ".f16" else (META[table], (n,))
            self._maps[key] = (
                np.memmap(self.folder / f"{table}{suffix}", dtype, "r", shape=shape)
                if n
                else np.zeros(shape, dtype)
            )
        return self._maps[key]

    def _row_layout(self, table: str, suffix: str) -> tuple[np.dtype, tuple[int, ...]]:
        return (np.dtype(np.float16), (self.dim,)) if suffix == ".f16" else (META[table], ())

    def _fd(self, table: str, suffix: str) -> int:
        name = f"{table}{suffix}"
        if name not in self._files:
            self._files[name] = open(self.folder / name, "rb", buffering=0)  # noqa: SIM115 (kept open)
        return self._files[name].fileno()

    def _pread_into(self, fd: int, buf: np.ndarray, offset: int, name: str) -> None:
        view, done = memoryview(buf).cast("B"), 0
        while done < len(view):  # a positioned read may return less than asked
            got = os.preadv(fd, [view[done:]], offset + done)
            if got <= 0:
                raise InputError(
                    f"{self.folder}: {name} is shorter than the manifest says; rebuild the index"
                )
            done += got

    def _row_bytes(self, table: str, suffix: str) -> int:
        dtype, shape = self._row_layout(table, suffix)
        return dtype.itemsize * int(np.prod(shape, dtype=np.int64))

    def read_range(self, table: str, suffix: str, start: int, stop: int) -> np.ndarray:
        """Rows start..stop of a table file (".f16" features or ".meta" records), read into memory."""
        dtype, shape = self._row_layout(table, suffix)
        start, stop = max(int(start), 0), min(int(stop), self.rows(table))
        out = np.empty((max(stop - start, 0), *shape), dtype)
        if len(out):
            row_bytes = self._row_bytes(table, suffix)
            self._pread_into(self._fd(table, suffix), out, start * row_bytes, f"{table}{suffix}")
        return out

    def read_rows(self, table: str, suffix: str, rows: np.ndarray) -> np.ndarray:
        """The given rows (any order, repeats allowed) of a table file, in that order. Distinct rows are read
        in file order; consecutive rows with one positioned read straight into place, rows less than
        READ_GAP bytes apart with one read of the span between them; nothing else is read."""
        dtype, shape = self._row_layout(table, suffix)
        rows = np.asarray(rows, np.int64).reshape(-1)
        if not len(rows):
            return np.empty((0, *shape), dtype)
        if rows.min() < 0 or rows.max() >= self.rows(table):
            raise DamagedIndex(
                f"{self.folder}: the index is damaged (a row refers to {table} row {int(rows.max())} of "
                f"{self.rows(table)}); rebuild it with `search3d-rec index build`"
            )
        row_bytes, name, fd = self._row_bytes(table, suffix), f"{table}{suffix}", self._fd(table, suffix)
        uniq, inverse = np.unique(rows, return_inverse=True)
        buf = np.empty((len(uniq), row_bytes), np.uint8)
        view, pread = memoryview(buf).cast("B"), os.preadv  # the loop runs once per read: keep it lean
        breaks = np.flatnonzero(np.diff(uniq) * row_bytes > READ_GAP + row_bytes) + 1
        starts, stops = np.r_[0, breaks], np.r_[breaks, len(uniq)]
        for a, b, first, last in zip(
            starts.tolist(), stops.tolist(), uniq[starts].tolist(), uniq[stops - 1].tolist(), strict=True
        ):
            if last - first == b - a - 1:  # consecutive rows: straight into place
                size = (b - a) * row_bytes
                if pread(fd, [view[a * row_bytes : b * row_bytes]], first * row_bytes) != size:
                    self._pread_into(fd, buf[a:b], first * row_bytes, name)  # short read: finish it
            else:
                span = np.empty((last + 1 - first, row_bytes), np.uint8)
                self._pread_into(fd, span, first * row_bytes, name)
                buf[a:b] = span[uniq[a:b] - first]
        return buf[inverse.reshape(-1)].view(dtype).reshape(len(rows), *shape)

    def feature_rows(self, table: str, rows: np.ndarray) -> np.ndarray:
        """(len(rows), D) float16 features of the given rows (positioned reads, see `read_rows`)."""
        return self.read_rows(table, ".f16", rows)

    def meta_rows(self, table: str, rows: np.ndarray) -> np.ndarray:
        """(len(rows),) metadata records of the given rows."""
        return self.read_rows(table, ".meta", rows)

    def parent_rows(self) -> np.ndarray:
        """(segments,) int64 parent object row of every segment: one small column, read once in chunks."""
        n = self.rows("segments")
        if self._parents is None or len(self._parents) != n:
            parents = np.concatenate(
                [np.zeros(0, np.int64)]
                + [
                    self.read_range("segments", ".meta", a, a + RANGE_ROWS)["parent_row"].astype(np.int64)
                    for a in range(0, n, RANGE_ROWS)
                ]
            )
            bad = (parents < 0) | (parents >= self.rows("objects"))
            if bad.any():
                raise DamagedIndex(
                    f"{self.folder}: the index is damaged (segment row {int(np.flatnonzero(bad)[0])} names "
                    "an object row that does not exist); rebuild it with `search3d-rec index build`"
                )
            self._parents = parents
        return self._parents

    def augmented(self, table: str, start: int, stop: int) -> np.ndarray:
        """(n, ann.padded_dim(D)) float32 rows [v, c, 0...] of an ANN table (see ann.py) for rows
        start..stop, written straight into the padded buffer FAISS takes (no intermediate copies)."""
        d = self.dim
        if table == "segments_avg":
            seg = self.read_range("segments", ".f16", start, stop)
            parent = self.read_range("segments", ".meta", start, stop)["parent_row"]
            obj = self.feature_rows("objects", parent)
            out = np.zeros((len(seg), ann.padded_dim(d)), np.float32)
            np.add(seg, obj, out=out[:, :d], dtype=np.float32)
            out[:, d] = _offset(seg) + _offset(obj)
            out[:, : d + 1] *= np.float32(0.5)
            return out
        feats = self.read_range(ANN_TABLES[table], ".f16", start, stop)
        out = np.zeros((len(feats), ann.padded_dim(d)), np.float32)
        out[:, :d] = feats
        out[:, d] = _offset(feats)
        return out

    def ann(self, table: str):
        """The FAISS index of an ANN table, or None while the table is searched exactly."""
        entry = self.manifest.get("ann", {}).get(table)
        if entry is None:
            return None
        if table not in self._ann:
            opened = self._files.get(f"ann:{table}")
            try:
                if opened is not None:  # a reader's index: the file opened with the manifest
                    opened.seek(0)
                    self._ann[table] = ann.read_from(opened)
                else:
                    self._ann[table] = ann.read(str(self.folder / entry["file"]))
            except RuntimeError as err:
                raise InputError(
                    f"{self.folder}: the ANN index of {table} is damaged ({' '.join(str(err).split())[:120]}); "
                    "rebuild the index with `search3d-rec index build`"
                ) from None
        return self._ann[table]

    def ann_entry(self, table: str) -> dict | None:
        return self.manifest.get("ann", {}).get(table)


def _open_dir(folder: Path) -> int:
    try:
        return os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except (FileNotFoundError, NotADirectoryError):
        raise InputError(
            f"{folder}: not a fleet index (no such folder); make one with `search3d-rec index build`"
        ) from None
    except OSError as err:
        raise InputError(f"{folder}: cannot read the index folder ({err.strerror or err})") from None


def _read_manifest(folder: Path, dir_fd: int | None = None) -> dict:
    """The manifest of the index at `folder` (read relative to `dir_fd` when given), checked."""
    try:
        fd = os.open(MANIFEST, os.O_RDONLY | os.O_CLOEXEC, dir_fd=dir_fd) if dir_fd is not None else None
        if fd is None:
            fd = os.open(folder / MANIFEST, os.O_RDONLY | os.O_CLOEXEC)
    except (FileNotFoundError, IsADirectoryError):
        raise InputError(
            f"{folder}: not a fleet index (no {MANIFEST}); make one with `search3d-rec index build`"
        ) from None
    except OSError as err:
        raise InputError(f"{folder / MANIFEST}: cannot read ({err.strerror or err})") from None
    try:
        with open(fd, "rb") as f:
            manifest = json.loads(f.read())
    except (OSError, ValueError) as err:
        raise InputError(
            f"{folder / MANIFEST}: corrupt fleet index manifest ({err}); rebuild with `index build`"
        ) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise InputError(f"{folder}: not a search3d-rec fleet index")
    if manifest.get("version", 0) > VERSION:
        raise InputError(f"{folder}: written by a newer search3d-rec (index v{manifest['version']}); upgrade")
    try:
        for table in META:
            int(manifest["rows"][table])
        int(manifest["encoder"]["dim"])
        list(manifest["recordings"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{folder / MANIFEST}: incomplete fleet index manifest; rebuild with `index build`") from None
    return manifest


def _offset(feats: np.ndarray) -> np.ndarray:
    """The offset c of each row: 0 for a unit feature, −1 for a zero one (unseen)."""
    return np.where(np.any(feats != 0, axis=1), np.float32(0.0), np.float32(-1.0))


def _empty_manifest(encoder_name: str, dim: int, exact_below: int) -> dict:
    return {
        "format": FORMAT,
        "version": VERSION,
        "encoder": {"name": encoder_name, "dim": int(dim)},
        "recordings": [],
        "rows": {"objects": 0, "segments": 0},
        "ann": {},
        "exact_below": int(exact_below),
    }


def _check_encoder(manifest: dict, scene, path: str) -> None:
    enc = manifest["encoder"]
    if scene.encoder_name != enc["name"] or int(scene.encoder_dim) != int(enc["dim"]):
        raise InputError(
            f"{path}: scene made with encoder {scene.encoder_name} (dim {scene.encoder_dim}) but the index holds "
            f"{enc['name']} (dim {enc['dim']}); rebuild that scene with --encoder {enc['name']} or make another index"
        )


def append_rows(folder: Path, manifest: dict, rows: SceneRows, scene: str, fingerprint: str) -> None:
    """Append one scene's rows to the table files and record it in `manifest` (not yet written)."""
    counts = manifest["rows"]
    rec = len(manifest["recordings"])
    obj_meta = rows.object_meta.copy()
    obj_meta["recording"] = rec
    seg_meta = rows.segment_meta.copy()
    seg_meta["recording"] = rec
    seg_meta["parent_row"] += counts["objects"]
    entry = {"name": rows.name, "scene": scene, "fingerprint": fingerprint}
    for table, feats, meta in (
        ("objects", rows.object_features, obj_meta),
        ("segments", rows.segment_features, seg_meta),
    ):
        n = counts[table]
        for suffix, data, row_bytes in (
            (".f16", feats, manifest["encoder"]["dim"] * 2),
            (".meta", meta, META[table].itemsize),
        ):
            with open(folder / f"{table}{suffix}", "ab") as f:
                f.truncate(n * row_bytes)  # drop what an interrupted add left past the manifest
                f.seek(n * row_bytes)
                f.write(np.ascontiguousarray(data).tobytes())
        entry[table] = [n, n + len(meta)]
        counts[table] = n + len(meta)
    manifest["recordings"].append(entry)


def update_ann(folder: Path, manifest: dict, nprobe: int = 32, refine: int = 40) -> None:
    """Bring every ANN table up to the row counts: train once a table reaches `exact_below`, else append."""
    index = FleetIndex(folder, manifest)
    for table, base in ANN_TABLES.items():
        rows = index.rows(base)
        entry = manifest["ann"].get(table)
        if entry is None and rows < max(index.exact_below, MIN_ANN_ROWS):
            continue
        get = lambda a, b, t=table: index.augmented(t, a, b)  # noqa: E731
        if entry is not None and ann.needs_retraining(
            entry.get("trained_rows", entry["rows"]), entry["nlist"], rows
        ):
            log.info("ANN %s: %d rows outgrew its %d lists, retraining", table, rows, entry["nlist"])
            nprobe, refine, entry = entry["nprobe"], entry["refine"], None
        if entry is None:
            nlist = ann.default_nlist(rows)
            faiss_index = ann.train(rows, index.dim, get, nlist)
            entry = {
                "rows": 0,
                "trained_rows": rows,
                **ann.AnnParams(nlist, nprobe, refine).as_dict(),
            }
        elif entry["rows"] == rows:
            continue
        else:
            faiss_index = index.ann(table)
        ann.add(faiss_index, entry["rows"], rows, index.dim, get)
        # a new file per version: the manifest names the one that matches its row counts, so a crash before
        # the manifest is replaced leaves the old pair intact (`write_manifest` removes the superseded file)
        entry["file"] = f"{table}.{rows}.ivfpq"
        tmp = temp_name(folder / entry["file"], "tmp")
        try:
            ann.write(faiss_index, str(tmp))
            os.replace(tmp, folder / entry["file"])
        finally:
            tmp.unlink(missing_ok=True)
        entry["rows"] = rows
        manifest["ann"][table] = entry
        log.info("ANN %s: %d rows, %d lists", table, rows, entry["nlist"])


def write_manifest(folder: Path, manifest: dict, commit: bool = True) -> None:
    """Replace the manifest, then remove ANN files it no longer names. `commit`: this is the index's
    commit point (its data on disk first, the rename inside `interrupts.committing`); False for the
    private folder of a build, which is committed by moving the folder."""
    guard = interrupts.committing(final=True) if commit else contextlib.nullcontext()
    with guard, atomic_output(folder / MANIFEST, "w", durable=True) as f:
        json.dump(manifest, f, indent=1)
    named = {entry["file"] for entry in manifest.get("ann", {}).values()}
    for path in Path(folder).glob("*.ivfpq"):
        if path.name not in named:
            path.unlink(missing_ok=True)


def add_scenes(
    folder: str | os.PathLike,
    scenes: Iterable[str],
    *,
    lock_wait_s: float = DEFAULT_WAIT_S,
    _manifest: dict | None = None,
) -> tuple[int, int]:
    """Append scene files to an index (already there with the same bytes: skipped). Returns (added, skipped).

    Holds the index's writer lock (waiting up to `lock_wait_s` for another writer) from reading the
    manifest to replacing it."""
    folder = Path(folder)
    if _manifest is not None:  # a new index being built in a private folder: nobody else writes there
        return _add_scenes(folder, list(scenes), _manifest, private=True)
    _read_manifest(folder)  # a folder that is no index is refused before a lock file is made in it
    with writer_lock(folder, lock_wait_s):
        return _add_scenes(folder, list(scenes), _read_manifest(folder), private=False)


def _add_scenes(folder: Path, scenes: list[str], manifest: dict, private: bool) -> tuple[int, int]:
    known = {r["name"]: r for r in manifest["recordings"]}
    added = skipped = 0
    for path in scenes:
        path = str(path)
        name = recording_name(path)
        scene = load_scene(path)
        fingerprint = file_fingerprint(path)
        if not manifest["encoder"]["name"]:
            manifest["encoder"] = {"name": scene.encoder_name, "dim": int(scene.encoder_dim)}
        _check_encoder(manifest, scene, path)
        if name in known:
            if known[name]["fingerprint"] == fingerprint:
                skipped += 1
                continue
            raise InputError(
                f"{path}: recording {name!r} is already in the index with different content; "
                "rebuild the index with `search3d-rec index build`"
            )
        append_rows(folder, manifest, scene_rows(scene, name), os.path.abspath(path), fingerprint)
        known[name] = manifest["recordings"][-1]
        added += 1
    if added:
        update_ann(folder, manifest)
        write_manifest(folder, manifest, commit=not private)
    return added, skipped


def build_index(
    scenes: list[str],
    out: str | os.PathLike,
    *,
    exact_below: int = EXACT_BELOW,
    lock_wait_s: float = DEFAULT_WAIT_S,
) -> FleetIndex:
    """A new index of `scenes` at `out` (built beside it, then moved into place; an old index is replaced,
    under its writer lock, so an `index add` running on it finishes first)."""
    if not scenes:
        raise InputError("no scene files given; pass .s3d files written by `run` or `batch`")
    out = Path(out)
    parent = out.resolve().parent
    if not parent.is_dir():
        raise InputError(f"{out}: folder {parent} does not exist")
    if out.exists() and not (out / MANIFEST).is_file():
        raise InputError(f"{out} exists and is not a fleet index; choose another --out")
    lock = writer_lock(out, lock_wait_s) if out.exists() else contextlib.nullcontext()
    with lock:
        _build_into(scenes, out, parent, exact_below)
    return FleetIndex.open(out)


def _build_into(scenes: list[str], out: Path, parent: Path, exact_below: int) -> None:
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    try:
        manifest = _empty_manifest("", 0, exact_below)
        for table in META:
            for suffix in (".f16", ".meta"):
                (tmp / f"{table}{suffix}").touch()
        add_scenes(tmp, scenes, _manifest=manifest)
        write_manifest(tmp, manifest, commit=False)
        (tmp / LOCK_FILE).touch()
        os.chmod(tmp, 0o755)
        with interrupts.committing(final=True):
            if out.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=parent))
                os.replace(out, old / "index")
                os.replace(tmp, out)
                shutil.rmtree(old, ignore_errors=True)
            else:
                try:
                    os.replace(tmp, out)
                except OSError as err:  # another build created `out` since it was checked
                    if err.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                        raise
                    raise InputError(
                        f"{out} was created by another `index build` meanwhile; rerun to replace it"
                    ) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
