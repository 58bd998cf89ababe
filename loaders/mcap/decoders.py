"""The MCAP message decoders: ROS 2 (CDR) and protobuf, per file (schema ids are per file)."""

from __future__ import annotations

import contextlib
import io


class MessageDecoders:
    """ROS 2 (CDR) and protobuf message decoders for one file (schema ids are per file), cached per schema."""

    def __init__(self) -> None:
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        self._factories = (Ros2Decoders(), ProtobufDecoders())
        self._cache: dict[int, object] = {}

    def decode(self, schema, message_encoding: str, data: bytes):
        fn = self._cache.get(schema.id)
        if fn is None:
            fn = self._cache[schema.id] = self._decoder(schema, message_encoding)
        return fn(data)

    def _decoder(self, schema, message_encoding: str):
        """The schema's decoder; for a schema that does not parse, one that raises what the parser said
        (parsed once; the ROS 2 message parser prints its complaint to stderr, here it is captured)."""
        said = io.StringIO()
        try:
            with contextlib.redirect_stderr(said):
                fn = next(
                    (d for fac in self._factories if (d := fac.decoder_for(message_encoding, schema))), None
                )
        except Exception as err:  # noqa: BLE001 - a damaged schema is the file's fault: its messages are skipped
            words = " ".join(said.getvalue().split()) or f"{type(err).__name__}: {err}"
            fn = _refuse(ValueError(f"schema {schema.name} does not parse ({words[:160]})"))
        if fn is None:
            fn = _refuse(ValueError(f"no decoder for {schema.name} ({message_encoding})"))
        return fn


def _refuse(err: Exception):
    def decode(data: bytes):
        raise err

    return decode
