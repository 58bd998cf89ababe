"""One pass over an MCAP log → `LogIndex` (`loaders.robotlog.index`), cached while the files are unchanged.

The records are walked here (chunks decompressed and CRC-checked, a cut-off file read up to the cut) and
every message goes to the shared `index_message` with a CDR header fast path; `messages.MessageReader`
reads single messages back by position.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path

from loaders.mcap.decoders import MessageDecoders
from loaders.robotlog.decode import cdr_header
from loaders.robotlog.index import Damage, LogIndex, MsgRef, finish_index, index_message
from search3d_rec.errors import InputError

MAGIC = b"\x89MCAP0\r\n"


# --- input files -------------------------------------------------------------------------------


def log_files(path: str | os.PathLike) -> list[Path]:
    """The .mcap file itself, or a rosbag2 directory's split files in order (name_0, name_1, …)."""
    p = Path(path)
    if p.is_dir():
        files = list(p.glob("*.mcap"))

        def order(f: Path) -> tuple[int, str]:
            tail = f.stem.rsplit("_", 1)[-1]
            return (int(tail) if tail.isdigit() else -1, f.name)

        return sorted(files, key=order)
    return [p]


def detect(path: str) -> bool:
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file() and any(p.glob("*.mcap"))
    if p.suffix.lower() == ".mcap":
        return True
    try:
        with open(p, "rb") as f:
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


# --- the index ---------------------------------------------------------------------------------


def _records(f, size: int, name: str, damage: Damage) -> Iterator[tuple[int, int, bytes]]:
    """(offset, opcode, body) of each top-level record of the data section; stops at DataEnd/Footer or
    where the file is cut off (noted in `damage`)."""
    from mcap.opcode import Opcode

    f.seek(0)
    if f.read(8) != MAGIC:
        raise InputError(
            f"{name} is not an MCAP file (no MCAP magic at its start); expected a .mcap log "
            "or a rosbag2 folder with metadata.yaml"
        )
    offset = 8
    while True:
        head = f.read(9)
        if len(head) < 9:
            break
        opcode, length = struct.unpack("<BQ", head)
        if opcode == Opcode.FOOTER:
            return
        if length > size - offset - 9:
            break
        body = f.read(length)
        yield offset, opcode, body
        offset += 9 + length
        if opcode == Opcode.DATA_END:
            return
    damage.truncated.append(
        f"{name} is truncated at byte {offset} of {size} (no footer: the recording was cut "
        f"off); {size - offset} trailing bytes could not be read"
    )


def build_index(files: list[Path]) -> LogIndex:
    """One pass over the log's records (see the module docstring)."""
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import breakup_chunk

    from loaders.mcap.messages import MessageReader

    index = LogIndex(files=files, container="mcap", messages=MessageReader)
    index.extra["channels"] = []  # per file: channel id → (topic, schema, message encoding)
    for file_i, path in enumerate(files):
        schemas: dict[int, Schema] = {}
        channels: dict[int, tuple[str, object, str]] = {}
        index.extra["channels"].append(channels)
        decoders = MessageDecoders()
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            for offset, opcode, body in _records(f, size, path.name, index.damage):
                stream = ReadDataStream(io.BytesIO(body))
                if opcode == Opcode.CHUNK:
                    try:
                        records = breakup_chunk(Chunk.read(stream), validate_crc=True)
                    except Exception:  # CRC mismatch, corrupt compression, cut-off chunk records
                        index.damage.bad_chunks += 1
                        index.damage.bad_chunk_bytes += len(body)
                        continue
                    located = [(r, offset, slot) for slot, r in enumerate(records)]
                elif opcode == Opcode.MESSAGE:
                    located = [(Message.read(stream, len(body)), offset, -1)]
                elif opcode == Opcode.SCHEMA:
                    located = [(Schema.read(stream), offset, -1)]
                elif opcode == Opcode.CHANNEL:
                    located = [(Channel.read(stream), offset, -1)]
                else:
                    continue
                for record, rec_offset, slot in located:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = (
                            record.topic,
                            schemas.get(record.schema_id),
                            record.message_encoding,
                        )
                    elif isinstance(record, Message) and record.channel_id in channels:
                        ref = MsgRef(file_i, rec_offset, slot, record.log_time, 0)
                        _add(index, channels[record.channel_id], record.data, ref, decoders)
    return finish_index(index)


def _add(index: LogIndex, channel: tuple[str, object, str], data: bytes, ref: MsgRef, decoders) -> None:
    topic, schema, encoding = channel
    index_message(
        index,
        topic,
        schema.name if schema is not None else "",
        ref,
        lambda: decoders.decode(schema, encoding, data),
        (lambda: cdr_header(data)) if encoding == "cdr" else None,
    )


def index_for(path: str | os.PathLike) -> LogIndex:
    """The log's index (one pass over its records, reused while the files are unchanged: opening a log
    and then posing it from its LiDAR reads it once); damage is logged in one warning line."""
    files = log_files(path)
    if not files:
        raise InputError(f"{path} holds no .mcap files; expected a .mcap log or a rosbag2 folder")
    for f in files:
        if not f.is_file():
            raise InputError(f"{f} does not exist; pass a .mcap file or a rosbag2 folder")
    return _index_of(tuple((str(f.resolve()), f.stat().st_size, f.stat().st_mtime_ns) for f in files))


@lru_cache(maxsize=4)
def _index_of(files: tuple[tuple[str, int, int], ...]) -> LogIndex:
    index = build_index([Path(f) for f, _, _ in files])
    return index
