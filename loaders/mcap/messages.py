"""Random access to single MCAP messages by `MsgRef`: one open handle per file, the last chunks cached,
ROS 2 (CDR) and protobuf decoders per file."""

from __future__ import annotations

import io
import os
import struct
import threading

from loaders.mcap.decoders import MessageDecoders
from loaders.robotlog.index import LogIndex, MsgRef


class MessageReader:
    """Reads single messages by `MsgRef`: one open handle per file, the last chunks cached."""

    def __init__(self, index: LogIndex) -> None:
        self._index = index
        self._reset()

    def _reset(self) -> None:
        self._files: dict[int, object] = {}
        self._pid = os.getpid()
        self._chunks: dict[tuple[int, int], list] = {}
        self._decoders: dict[int, MessageDecoders] = {}
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:  # picklable: open files and decoders are recreated on demand
        return {"_index": self._index}

    def __setstate__(self, state: dict) -> None:
        self._index = state["_index"]
        self._reset()

    def _handle(self, file_i: int):
        if self._pid != os.getpid():  # forked: handles are not shared between processes
            self._files, self._pid = {}, os.getpid()
        if file_i not in self._files:
            self._files[file_i] = open(self._index.files[file_i], "rb")  # kept open while frames are read
        return self._files[file_i]

    def _record(self, ref: MsgRef):
        with self._lock:  # one seek + read at a time per reader
            return self._record_unlocked(ref)

    def _record_unlocked(self, ref: MsgRef):
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk, Message
        from mcap.stream_reader import breakup_chunk

        key = (ref.file, ref.offset)
        if ref.slot >= 0 and key in self._chunks:
            return self._chunks[key][ref.slot]
        f = self._handle(ref.file)
        f.seek(ref.offset)
        _, length = struct.unpack("<BQ", f.read(9))
        stream = ReadDataStream(io.BytesIO(f.read(length)))
        if ref.slot < 0:
            return Message.read(stream, length)
        records = breakup_chunk(Chunk.read(stream), validate_crc=True)
        if len(self._chunks) >= 2:
            self._chunks.pop(next(iter(self._chunks)))
        self._chunks[key] = records
        return records[ref.slot]

    def decode(self, ref: MsgRef):
        record = self._record(ref)
        _, schema, encoding = self._index.extra["channels"][ref.file][record.channel_id]
        with self._lock:
            decoders = self._decoders.setdefault(ref.file, MessageDecoders())
        return decoders.decode(schema, encoding, record.data)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}
