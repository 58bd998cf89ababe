"""A ROS 1 bag whose index cannot be used (a recording that was never closed has `index_pos` 0; a copy cut
short loses the index at its end): its chunks are walked from the start, as `rosbag reindex` does, and
rosbags' reader is given the connections and the per-message index found in them.

Bag format 2.0: after the `#ROSBAG V2.0` line and the bag header record, chunk records follow, each
with index-data records after it; a chunk's data holds connection records and message-data records.
A chunk cut off mid-way keeps the complete records before the cut when it is uncompressed; a compressed
one that does not decompress is lost. Both are counted in the damage note.
"""

from __future__ import annotations

import io
import os
from collections import defaultdict
from pathlib import Path

from search3d_rec.errors import InputError


def reindex_ros1(path: Path, why: str):
    """(opened rosbags Reader with a rebuilt index, damage notes); InputError when nothing is readable."""
    from rosbags.interfaces import (
        Connection,
        ConnectionExtRosbag1,
        MessageDefinition,
        MessageDefinitionFormat,
    )
    from rosbags.rosbag1.reader import Chunk, Header, IndexData, Reader, RecordType, decompressors
    from rosbags.typesys.msg import normalize_msgtype

    size = path.stat().st_size
    reader = Reader(path)
    reader.bio = path.open("rb")
    bio = reader.bio
    if bio.readline() != b"#ROSBAG V2.0\n":
        reader.bio.close()
        raise InputError(
            f"{path.name} is not a ROS 1 bag (no '#ROSBAG V2.0' line at its start); expected a .bag "
            "recorded by rosbag or the RealSense Viewer"
        )
    connections: dict[int, Connection] = {}
    indexes: dict[int, list] = defaultdict(list)
    lost_chunks = cut_records = 0
    truncated_at = None

    def connection(header: Header, data: bytes) -> None:
        cid = header.get_uint32("conn")
        if cid in connections:
            return
        inner = Header.read(io.BytesIO(len(data).to_bytes(4, "little") + data))  # the fields, length-prefixed
        connections[cid] = Connection(
            cid,
            header.get_string("topic"),
            normalize_msgtype(inner.get_string("type")),
            MessageDefinition(MessageDefinitionFormat.MSG, inner.get_string("message_definition")),
            inner.get_string("md5sum"),
            0,
            ConnectionExtRosbag1(None, None),
            reader,
        )

    try:
        Header.read(bio, RecordType.BAGHEADER)
        bio.seek(int.from_bytes(bio.read(4), "little"), os.SEEK_CUR)
    except Exception:
        bio.close()
        raise InputError(f"{path.name}: the bag header is unreadable ({why}); the file is not a usable bag") from None
    while True:
        start = bio.tell()
        if start >= size:
            break
        try:
            header = Header.read(bio)
            op = header.get_uint8("op")
            length = int.from_bytes(bio.read(4), "little")
        except Exception:
            truncated_at = start
            break
        datapos = bio.tell()
        available = min(length, size - datapos)
        if op == RecordType.CHUNK:
            compression = header.get_string("compression")
            raw = bio.read(available)
            decompress = decompressors.get(compression)
            if available < length and compression in PARTIAL:
                decompress = PARTIAL[compression]  # the complete blocks before the cut
            try:
                data = decompress(raw)
            except Exception:
                lost_chunks += 1
                if available < length:
                    truncated_at = start
                    break
                continue
            complete = _walk_chunk(data, start, connection, indexes)
            cut_records += complete[1]
            reader.chunks[start] = Chunk(available, datapos, decompress)
            if available < length:
                truncated_at = start
                break
        else:
            if available < length:
                truncated_at = start
                break
            bio.seek(length, os.SEEK_CUR)
    if not connections or not any(indexes.values()):
        bio.close()
        raise InputError(
            f"{path.name} is damaged and no message could be read from it ({why}); re-copy the bag, or "
            "run `rosbag reindex` on a copy"
        )
    reader.connections = [c._replace(msgcount=len(indexes[c.id])) for c in connections.values()]
    reader.indexes = {c.id: sorted(IndexData(*e) for e in indexes[c.id]) for c in connections.values()}
    notes = [f"index unusable ({_plain(why)}), re-indexed from its chunks"]
    if truncated_at is not None:
        notes.append(f"cut off at byte {size} (the record at byte {truncated_at} is incomplete)")
    if lost_chunks:
        notes.append(f"{lost_chunks} chunk(s) could not be decompressed and were skipped")
    if cut_records:
        notes.append(f"{cut_records} incomplete record(s) at the end of a chunk were skipped")
    return reader, notes


def _plain(text: str) -> str:
    """rosbags' error text without its tuple punctuation, short."""
    text = text.replace("('", "").replace("',)", "").replace('("', "").replace('",)', "")
    return " ".join(text.split())[:80]


def _lz4_partial(raw: bytes) -> bytes:
    import lz4.frame

    return lz4.frame.LZ4FrameDecompressor().decompress(raw)


def _bz2_partial(raw: bytes) -> bytes:
    import bz2

    return bz2.BZ2Decompressor().decompress(raw)


PARTIAL = {"lz4": _lz4_partial, "bz2": _bz2_partial, "none": lambda raw: raw}


def _walk_chunk(data: bytes, chunk_pos: int, connection, indexes) -> tuple[int, int]:
    """Connection and message records of one (possibly cut) chunk → (messages, incomplete records)."""
    from rosbags.rosbag1.reader import Header, RecordType

    bio = io.BytesIO(data)
    found = 0
    while bio.tell() < len(data):
        offset = bio.tell()
        try:
            header = Header.read(bio)
            op = header.get_uint8("op")
            length = int.from_bytes(bio.read(4), "little")
            body = bio.read(length)
            if len(body) < length:
                return found, 1
        except Exception:
            return found, 1
        if op == RecordType.CONNECTION:
            connection(header, body)
        elif op == RecordType.MSGDATA:
            indexes[header.get_uint32("conn")].append((header.get_time("time"), chunk_pos, offset))
            found += 1
    return found, 0
