"""The bag containers, read with `rosbags`: a rosbag2 folder or a lone `.db3` (sqlite3 storage) and a ROS 1
`.bag` (format 2.0). One pass feeds every message to the shared robot-log index; `BagMessages` reads
single messages back by position.

Positions (`MsgRef`): ROS 1 — `offset` is the chunk's file position and `slot` the record's offset inside
the decompressed chunk (what the bag's own index stores); sqlite3 — `offset` is the connection id and
`slot` the message's rank among that connection's messages with the same log time (found again through
the storage's timestamp index), or `offset` = -1 and `slot` the row id after a salvage read.
"""

from __future__ import annotations

import io
import logging
import os
import threading
from collections import Counter
from pathlib import Path

from loaders.robotlog.decode import cdr_header, ros1_header
from loaders.robotlog.index import LogIndex, MsgRef, finish_index, index_message
from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")

SQLITE_MAGIC = b"SQLite format 3\x00"
ROS1_MAGIC = b"#ROSBAG V2.0\n"


# --- which files ---------------------------------------------------------------------------------


def sqlite_files(path: Path) -> list[Path]:
    """The .db3 file itself, or a rosbag2 folder's sqlite3 split files in order (name_0, name_1, …)."""
    if path.is_file():
        return [path]

    def order(f: Path) -> tuple[int, str]:
        tail = f.stem.rsplit("_", 1)[-1]
        return (int(tail) if tail.isdigit() else -1, f.name)

    return sorted((f for f in path.iterdir() if f.is_file() and has_magic(f, SQLITE_MAGIC)), key=order)


def has_magic(path: Path, magic: bytes) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(magic)) == magic
    except OSError:
        return False


# --- types ---------------------------------------------------------------------------------------


_STORES: dict[tuple, object] = {}  # one typestore per bag file and process (its deserializers are compiled once)


def typestore_for(connections, ros1: bool, key: object = None):
    """A rosbags typestore with the bag's own message definitions (ROS 1 bags and rosbag2 schema ≥ 4
    embed them), falling back to the distribution's standard types (Noetic, Humble) for the rest;
    reused for the same `key` (the file) within a process."""
    cache_key = (key, ros1, os.getpid())
    if key is not None and cache_key in _STORES:
        return _STORES[cache_key]
    store = _typestore(connections, ros1)
    if key is not None:
        if len(_STORES) >= 8:
            _STORES.pop(next(iter(_STORES)))
        _STORES[cache_key] = store
    return store


def _file_key(path: Path) -> tuple:
    st = path.stat()
    return (str(path), st.st_size, st.st_mtime_ns)


def _typestore(connections, ros1: bool):
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    default = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types: dict = {}
    for conn in connections:
        definition = conn.msgdef
        if not definition.data:
            continue
        try:
            if definition.format.name == "MSG":
                types.update(get_types_from_msg(definition.data, conn.msgtype))
            elif definition.format.name == "IDL":
                sep = "=" * 80 + "\n"
                blocks = definition.data.split(sep)[1:] if definition.data.startswith(sep) else [definition.data]
                for block in blocks:
                    types.update(get_types_from_idl(block.split("\n", 1)[1] if block.startswith("IDL: ") else block))
        except Exception:  # an unparsable definition: the standard type (if any) is used instead
            continue
    store = get_typestore(Stores.EMPTY)
    store.register({**default.fielddefs, **types})
    return store


# --- ROS 1 -----------------------------------------------------------------------------------------


def open_ros1(path: Path):
    """rosbags' ROS 1 reader, opened; a bag whose index is missing or cut off (a recording that was not
    closed, a copy cut short) is re-indexed from its chunks (`loaders.rosbag.recover`)."""
    from rosbags.rosbag1 import Reader, ReaderError

    reader = Reader(path)
    try:
        reader.open()
        return reader, []
    except ReaderError as err:
        from loaders.rosbag.recover import reindex_ros1

        return reindex_ros1(path, str(err))
    except (OSError, ValueError, AssertionError, KeyError, IndexError) as err:  # a mangled header
        from loaders.rosbag.recover import reindex_ros1

        return reindex_ros1(path, str(err) or type(err).__name__)


def ros1_record(reader, chunk_cache: dict, chunk_pos: int, offset: int) -> tuple[int, bytes]:
    """(connection id, data) of the message record at `offset` in the chunk at `chunk_pos`."""
    from rosbags.rosbag1.reader import Header, RecordType, read_bytes, read_uint32

    data = chunk_cache.get(chunk_pos)
    if data is None:
        chunk = reader.chunks[chunk_pos]
        reader.bio.seek(chunk.datapos)
        data = chunk.decompressor(read_bytes(reader.bio, chunk.datasize))
        if len(chunk_cache) >= 2:
            chunk_cache.pop(next(iter(chunk_cache)))
        chunk_cache[chunk_pos] = data
    bio = io.BytesIO(data)
    bio.seek(offset)
    while True:
        header = Header.read(bio)
        op = header.get_uint8("op")
        if op != RecordType.CONNECTION:
            break
        bio.seek(read_uint32(bio), os.SEEK_CUR)
    if op != RecordType.MSGDATA:
        raise ValueError(f"no message record at offset {offset} of the chunk at byte {chunk_pos}")
    return header.get_uint32("conn"), read_bytes(bio, read_uint32(bio))


def index_ros1(path: Path) -> LogIndex:
    reader, notes = open_ros1(path)
    index = LogIndex(files=[path], container="rosbag1", messages=BagMessages)
    index.damage.notes += notes
    try:
        store = typestore_for(reader.connections, ros1=True, key=_file_key(path))
        conns = {c.id: c for c in reader.connections}
        entries = sorted((e.chunk_pos, e.offset, e.time, cid) for cid, es in reader.indexes.items() for e in es)
        cache: dict = {}
        lost = Counter()
        for chunk_pos, offset, log_time, cid in entries:
            conn = conns[cid]
            try:
                _, data = ros1_record(reader, cache, chunk_pos, offset)
            except Exception:
                lost[conn.topic] += 1
                continue
            ref = MsgRef(0, chunk_pos, offset, int(log_time), 0)
            decode = lambda d=data, t=conn.msgtype: store.deserialize_ros1(d, t)  # noqa: E731
            index_message(index, conn.topic, conn.msgtype, ref, decode, lambda d=data: ros1_header(d))
            _extra(index, conn, decode)
        for topic, n in lost.items():
            index.damage.undecodable[topic] += n
    finally:
        reader.close()
    from loaders.rosbag.realsense import apply_realsense

    apply_realsense(index)
    return finish_index(index)


# --- rosbag2 sqlite3 --------------------------------------------------------------------------------


def open_sqlite(path: Path):
    """rosbags' sqlite3 storage reader for one .db3, opened (read-only, immutable: never locks)."""
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    reader = Sqlite3Reader(path)
    try:
        reader.open()
    except ReaderError as err:
        raise InputError(
            f"{path.name} is not a readable rosbag2 sqlite3 database ({_short(err).replace(str(path), path.name)}); re-copy the "
            "recording, or run `sqlite3 FILE .recover` on a copy"
        ) from None
    return reader


def _short(err: Exception) -> str:
    text = " ".join(str(err).split())
    return text if len(text) < 160 else text[:157] + "…"


def index_sqlite(files: list[Path]) -> LogIndex:
    index = LogIndex(files=files, container="rosbag2", messages=BagMessages)
    for file_i, path in enumerate(files):
        _note_open_writer(index, path)
        reader = open_sqlite(path)
        try:
            store = typestore_for(reader.connections, ros1=False, key=_file_key(path))
            index.extra.setdefault("types", {}).update({c.id: c.msgtype for c in reader.connections})
            _walk_sqlite(index, file_i, reader, store)
        finally:
            reader.close()
    from loaders.rosbag.realsense import apply_realsense

    apply_realsense(index)
    return finish_index(index)


def _note_open_writer(index: LogIndex, path: Path) -> None:
    """A -journal/-wal beside the database: a writer had it open (locked, or killed mid-transaction);
    only what it had committed to the database file is read."""
    for suffix in ("-journal", "-wal"):
        side = path.with_name(path.name + suffix)
        if side.is_file() and side.stat().st_size > 0:
            index.damage.notes.append(
                f"{path.name} locked or not closed ({side.name} beside it): only its committed messages are read"
            )


def _add_sqlite(index: LogIndex, conn, log_time: int, data: bytes, ref: MsgRef, store) -> None:
    decode = lambda d=data, t=conn.msgtype: store.deserialize_cdr(d, t)  # noqa: E731
    index_message(index, conn.topic, conn.msgtype, ref, decode, lambda d=data: cdr_header(d))
    _extra(index, conn, decode)


def _extra(index: LogIndex, conn, decode) -> None:
    """Messages the RealSense layout needs beyond the shared index (extrinsics, depth units)."""
    from loaders.rosbag import realsense

    if realsense.wanted(conn.topic, conn.msgtype):
        try:
            realsense.collect(index, conn.topic, decode())
        except Exception:
            index.damage.undecodable[conn.topic] += 1


def _walk_sqlite(index: LogIndex, file_i: int, reader, store) -> None:
    """Every message in log-time order through rosbags; a database that fails part-way (a corrupt page)
    is read again row by row, skipping and counting the rows that cannot be read."""
    seen: Counter = Counter()
    try:
        for conn, log_time, data in reader.messages(reader.connections):
            key = (conn.id, int(log_time))
            ref = MsgRef(file_i, conn.id, seen[key], int(log_time), 0)
            seen[key] += 1
            _add_sqlite(index, conn, int(log_time), data, ref, store)
        return
    except Exception as err:  # apsw.CorruptError and friends, raised mid-iteration
        why = _short(err)
    _salvage_sqlite(index, file_i, reader, store, why)


def _salvage_sqlite(index: LogIndex, file_i: int, reader, store, why: str) -> None:
    """Row-by-row reading of a damaged messages table (the refs then point at row ids)."""
    if file_i == 0:  # the ordered pass is redone from scratch
        index.topics.clear()
        index.camera_infos.clear()
        index.poses.clear()
        index.tf = type(index.tf)()
        index.tf_samples = 0
    else:
        for info in index.topics.values():
            info.refs = [r for r in info.refs if r.file != file_i]
    conns = {c.id: c for c in reader.connections}
    db = reader.dbconn
    try:
        (last,) = db.execute("SELECT max(id) FROM messages").fetchone()
    except Exception:
        last = None
    if not last:
        raise InputError(
            f"{index.files[file_i].name}: the rosbag2 database is corrupt and no message can be read "
            f"({why}); re-copy the recording, or run `sqlite3 FILE .recover` on a copy"
        )
    bad = 0
    for row in range(1, int(last) + 1):
        try:
            got = db.execute("SELECT topic_id, timestamp, data FROM messages WHERE id = ?", (row,)).fetchone()
        except Exception:
            bad += 1
            continue
        if got is None or got[0] not in conns:
            continue
        cid, log_time, data = got
        _add_sqlite(index, conns[cid], int(log_time), data, MsgRef(file_i, -1, row, int(log_time), 0), store)
    index.damage.notes.append(f"database damaged ({why[:60]}): read row by row, {bad} unreadable row(s) skipped")


# --- random access ------------------------------------------------------------------------------------


class BagMessages:
    """Reads single messages of an indexed bag by `MsgRef` (one open reader per file and process)."""

    def __init__(self, index: LogIndex) -> None:
        self._index = index
        self._reset()

    def _reset(self) -> None:
        self._pid = os.getpid()
        self._readers: dict[int, object] = {}
        self._stores: dict[int, object] = {}
        self._chunks: dict[int, bytes] = {}
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:  # picklable: readers are reopened on demand
        return {"_index": self._index}

    def __setstate__(self, state: dict) -> None:
        self._index = state["_index"]
        self._reset()

    def _reader(self, file_i: int):
        if self._pid != os.getpid():  # forked: handles are not shared between processes
            self._readers, self._chunks, self._pid = {}, {}, os.getpid()
        if file_i not in self._readers:
            path = self._index.files[file_i]
            if self._index.container == "rosbag1":
                reader, _ = open_ros1(path)
                self._stores[file_i] = typestore_for(reader.connections, ros1=True, key=_file_key(path))
            else:
                reader = open_sqlite(path)
                self._stores[file_i] = typestore_for(reader.connections, ros1=False, key=_file_key(path))
            self._readers[file_i] = reader
        return self._readers[file_i]

    def decode(self, ref: MsgRef):
        with self._lock:
            reader = self._reader(ref.file)
            store = self._stores[ref.file]
            if self._index.container == "rosbag1":
                cid, data = ros1_record(reader, self._chunks, ref.offset, ref.slot)
                conn = next(c for c in reader.connections if c.id == cid)
                return store.deserialize_ros1(data, conn.msgtype)
            if ref.offset < 0:
                got = reader.dbconn.execute(
                    "SELECT topic_id, data FROM messages WHERE id = ?", (ref.slot,)
                ).fetchone()
                if got is None:
                    raise ValueError(f"row {ref.slot} is gone")
                conn = next(c for c in reader.connections if c.id == got[0])
                return store.deserialize_cdr(got[1], conn.msgtype)
            conn = next(c for c in reader.connections if c.id == ref.offset)
            for k, (_, _, data) in enumerate(reader.messages([conn], ref.log_time, ref.log_time + 1)):
                if k == ref.slot:
                    return store.deserialize_cdr(data, conn.msgtype)
            raise ValueError(f"{conn.topic}: no message at log time {ref.log_time}")

    def close(self) -> None:
        for reader in self._readers.values():
            try:
                reader.close()
            except Exception:
                pass
        self._readers = {}

