"""The MCAP message decoders: ROS 2 (CDR) and protobuf, per file (schema ids are per file)."""

from __future__ import annotations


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
            fn = next(
                (d for fac in self._factories if (d := fac.decoder_for(message_encoding, schema))), None
            )
            if fn is None:
                raise ValueError(f"no decoder for {schema.name} ({message_encoding})")
            self._cache[schema.id] = fn
        return fn(data)
