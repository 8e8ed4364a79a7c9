"""MCAP episode files: channels named by Zenoh key, JSON messages with JSON Schemas.

Every channel's schema is the message model's JSON Schema in the subset Foxglove
parses (`schemas.foxglove_schema`, encoding `jsonschema`), images are
foxglove.CompressedImage in JSON, so files open in Foxglove as they are.
Chunks are zstd and small, and the file is flushed often, so a crash loses at most
the last flush interval; `repair` rewrites a truncated file into a valid one.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

import schemas as s

PROFILE = ""
LIBRARY = "pnr-recorder"


class EpisodeWriter:
    def __init__(self, path: Path | IO[bytes], chunk_size: int = 256 * 1024):
        """`path` is a file to create, or an open binary stream (benchmarks, tests)."""
        if isinstance(path, Path):
            self.path = path
            # "xb": an existing episode is never overwritten (FileExistsError instead)
            self.file: IO[bytes] = open(path, "xb")  # noqa: SIM115 - closed in finish()
        else:
            self.path, self.file = Path("<stream>"), path
        self.writer = Writer(self.file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.messages = 0
        self.bytes = 0
        self.closed = False

    def channel(self, key: str, model: type[s.Message]) -> int:
        ch = self._channels.get(key)
        if ch is None:
            name = s.schema_name(model)
            sid = self._schemas.get(name)
            if sid is None:
                data = json.dumps(s.foxglove_schema(model)).encode()
                sid = self.writer.register_schema(name=name, encoding="jsonschema", data=data)
                self._schemas[name] = sid
            ch = self.writer.register_channel(topic=key, message_encoding="json", schema_id=sid)
            self._channels[key] = ch
        return ch

    def add(self, key: str, model: type[s.Message], data: bytes, log_ns: int, pub_ns: int) -> None:
        ch = self.channel(key, model)
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        self.writer.add_message(ch, log_time=log_ns, data=data, publish_time=pub_ns, sequence=seq)
        self.messages += 1
        self.bytes += len(data)

    def metadata(self, name: str, values: dict[str, object]) -> None:
        self.writer.add_metadata(name, {k: _text(v) for k, v in values.items()})

    def attach(self, name: str, media_type: str, data: bytes) -> None:
        now = time.time_ns()
        self.writer.add_attachment(
            create_time=now, log_time=now, name=name, media_type=media_type, data=data
        )

    def flush(self) -> None:
        self.writer.flush()
        self.file.flush()

    def finish(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.writer.finish()
            self.file.flush()
            if self.path != Path("<stream>"):
                os.fsync(self.file.fileno())  # a power cut after close keeps the episode
        finally:
            self.file.close()


def _text(v: object) -> str:
    return v if isinstance(v, str) else json.dumps(v)


@dataclass
class Record:
    key: str
    schema_name: str
    data: bytes
    log_ns: int
    pub_ns: int


class McapFile:
    """One valid MCAP file open for reading: its metadata, attachments and messages
    through one handle (the summary section says where each lies)."""

    def __init__(self, path: Path):
        self.path = path
        self._file = open(path, "rb")
        try:
            self.reader = make_reader(self._file)  # for what the methods here do not cover
        except BaseException:
            self._file.close()
            raise

    def metadata(self) -> dict[str, dict[str, str]]:
        return {m.name: dict(m.metadata) for m in self.reader.iter_metadata()}

    def attachment(self, name: str) -> bytes | None:
        """The data of the attachment called `name`, or None without one."""
        for att in self.reader.iter_attachments():
            if att.name == name:
                return att.data
        return None

    def messages(self) -> Iterator[Record]:
        """Messages in log-time order."""
        for schema, channel, message in self.reader.iter_messages(log_time_order=True):
            yield Record(
                channel.topic,
                schema.name if schema else "",
                message.data,
                message.log_time,
                message.publish_time,
            )

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> McapFile:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()


def read_messages(path: Path) -> Iterator[Record]:
    """Messages of a valid MCAP file in log-time order."""
    with McapFile(path) as f:
        yield from f.messages()


DESCRIPTION_ATTACHMENT = "robot_description.json"  # the robot's RobotDescription, as answered


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    with McapFile(path) as f:
        return f.metadata()


def salvage(path: Path) -> tuple[list[Schema], list[Channel], list[Message], list[Metadata], str]:
    """Every complete record of a possibly truncated file, in file order."""
    schemas: list[Schema] = []
    channels: list[Channel] = []
    messages: list[Message] = []
    metadata: list[Metadata] = []
    status = "complete"
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas.append(rec)
                elif isinstance(rec, Channel):
                    channels.append(rec)
                elif isinstance(rec, Message):
                    messages.append(rec)
                elif isinstance(rec, Metadata):
                    metadata.append(rec)
        except (McapError, EOFError, ValueError, OSError, Exception) as err:  # noqa: BLE001
            status = f"truncated: {type(err).__name__}"
    return schemas, channels, messages, metadata, status
