"""Read a recording back, also one cut short by a power loss or a full disk.

``mcap``'s seeking reader needs the summary at the end of the file, which a truncated file
does not have. This reader streams the file from the start instead and keeps every record
up to the first one that is incomplete or corrupt: each chunk is checked (its CRC, its zstd
frame) before its messages count, so a half-written last chunk is dropped whole and every
complete chunk before it is used.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

MAX_RECORD_BYTES = 1 << 30  # no record of ours comes near; a garbage length stops the read


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    channel_id: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes

    def decode(self) -> Any:
        return msgspec.json.decode(self.data)

    def decode_as(self, message_type: type[Any]) -> Any:
        """Decode into one of the message structs (unknown fields ignored only where the
        struct allows it)."""
        return msgspec.json.decode(self.data, type=message_type)


@dataclass
class Recording:
    path: Path | None
    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[RecordedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks: int = 0
    complete: bool = False
    """True when the file ended properly (footer read): nothing was lost."""
    error: str | None = None
    """Why reading stopped early, for a truncated or corrupt file."""

    def topic(self, topic: str) -> list[RecordedMessage]:
        return [message for message in self.messages if message.topic == topic]

    def topics(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for message in self.messages:
            counts[message.topic] = counts.get(message.topic, 0) + 1
        return counts

    def channel_schema(self, channel_id: int) -> tuple[Schema | None, dict[str, Any] | None]:
        channel = self.channels.get(channel_id)
        schema = self.schemas.get(channel.schema_id) if channel is not None else None
        if schema is None or schema.encoding != "jsonschema":
            return schema, None
        return schema, json.loads(schema.data)

    def metadata_json(self, name: str) -> Any:
        """A metadata record stored as ``{"json": ...}`` (request, config), decoded."""
        record = self.metadata.get(name)
        return json.loads(record["json"]) if record and "json" in record else None


def _records(stream: IO[bytes]) -> Iterator[Any]:
    reader = StreamReader(stream, emit_chunks=True, record_size_limit=MAX_RECORD_BYTES)
    yield from reader.records


def read_recording(source: str | Path | IO[bytes]) -> Recording:
    """Everything usable in the file, in file order; never raises for a damaged file.

    Raises ``OSError`` only when the file cannot be opened at all.
    """
    if isinstance(source, (str, Path)):
        with open(source, "rb") as stream:
            recording = _read(stream)
        recording.path = Path(source)
        return recording
    return _read(source)


def _read(stream: IO[bytes]) -> Recording:
    recording = Recording(path=None)
    records = _records(stream)
    footer = False
    while True:
        try:
            record = next(records)
        except StopIteration:  # the stream reader stops only after footer and magic
            recording.complete = footer
            if not footer:
                recording.error = "file ends without a footer"
            return recording
        except Exception as error:  # truncated or corrupt: keep what came before
            recording.error = f"stopped at a broken record: {type(error).__name__}: {error}"
            return recording
        if isinstance(record, Chunk):
            try:
                inner = breakup_chunk(record, validate_crc=True)
            except Exception as error:
                recording.error = f"stopped at a broken chunk: {type(error).__name__}: {error}"
                return recording
            recording.chunks += 1
            for item in inner:
                _take(recording, item)
        else:
            _take(recording, record)
        if isinstance(record, Footer):
            footer = True


def _take(recording: Recording, record: Any) -> None:
    if isinstance(record, Header):
        recording.profile, recording.library = record.profile, record.library
    elif isinstance(record, Schema):
        recording.schemas[record.id] = record
    elif isinstance(record, Channel):
        recording.channels[record.id] = record
    elif isinstance(record, Message):
        channel = recording.channels.get(record.channel_id)
        recording.messages.append(
            RecordedMessage(
                topic=channel.topic if channel is not None else f"<channel {record.channel_id}>",
                channel_id=record.channel_id,
                log_time_ns=record.log_time,
                publish_time_ns=record.publish_time,
                data=record.data,
            )
        )
    elif isinstance(record, Metadata):
        recording.metadata[record.name] = dict(record.metadata)
    elif isinstance(record, DataEnd):
        pass


@dataclass(frozen=True)
class SchemaProblem:
    topic: str
    index: int
    """Position of the message among those of its topic."""
    message: str


def validate_recording(recording: Recording, limit: int = 100) -> list[SchemaProblem]:
    """Check every JSON message against the JSON Schema stored with its channel.

    A channel without a JSON Schema, a message that is not JSON, or one that breaks its
    schema is a problem; at most ``limit`` are returned.
    """
    import jsonschema  # only the analysis needs it; the daemon never validates its own output

    validators: dict[int, Any] = {}
    problems: list[SchemaProblem] = []
    seen: dict[str, int] = {}
    for message in recording.messages:
        index = seen.get(message.topic, 0)
        seen[message.topic] = index + 1
        if message.channel_id not in validators:
            _schema, schema = recording.channel_schema(message.channel_id)
            if schema is None:
                validators[message.channel_id] = None
            else:
                cls = jsonschema.validators.validator_for(schema, jsonschema.Draft202012Validator)
                validators[message.channel_id] = cls(schema)
        validator = validators[message.channel_id]
        if validator is None:
            problems.append(SchemaProblem(message.topic, index, "channel has no JSON Schema"))
        else:
            try:
                document = json.loads(message.data)
            except ValueError as error:
                problems.append(SchemaProblem(message.topic, index, f"not JSON: {error}"))
            else:
                for broken in validator.iter_errors(document):
                    path = "/".join(str(p) for p in broken.absolute_path)
                    problems.append(
                        SchemaProblem(message.topic, index, f"{path}: {broken.message}")
                    )
                    break
        if len(problems) >= limit:
            break
    return problems
