"""How messages travel on Zenoh: JSON payloads, except images.

Images take the binary path the contract allows: the payload is the JPEG (or PNG)
itself with Zenoh encoding `image/jpeg`, and the rest of the foxglove.CompressedImage
(timestamp, frame_id, format, seq) rides in the Zenoh attachment as JSON. A plain
zenoh-python subscriber can `cv2.imdecode` the payload as it is, and the typed layer
skips base64 (measured 3.3x round-trip cost for JSON images, docs/BENCHMARKS.md).
A JSON foxglove.CompressedImage without attachment is accepted as well. MCAP keeps
JSON for every channel (see recorder), so files stay Foxglove-readable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from schemas.codec import DecodeError, decode, encode
from schemas.images import image_problem
from schemas.messages import CompressedImage, Message, Name, NonNegativeInt, Time

M = TypeVar("M", bound=Message)

JSON_ENCODING = "application/json"
_MAGIC = {"jpeg": b"\xff\xd8\xff", "png": b"\x89PNG\r\n\x1a\n"}
_ENCODING = {"jpeg": "image/jpeg", "png": "image/png"}


class ImageHeader(BaseModel):
    """The attachment of a binary image: CompressedImage without its data."""

    model_config = ConfigDict(extra="forbid")
    seq: NonNegativeInt = 0
    timestamp: Time
    frame_id: Name
    format: str = Field(pattern="^(jpeg|png)$")


@dataclass(frozen=True)
class Wire:
    payload: bytes
    encoding: str
    attachment: bytes | None = None


def to_wire(msg: Message) -> Wire:
    if isinstance(msg, CompressedImage):
        header = ImageHeader(
            seq=msg.seq, timestamp=msg.timestamp, frame_id=msg.frame_id, format=msg.format
        )
        return Wire(msg.data, _ENCODING[msg.format], header.__pydantic_serializer__.to_json(header))
    return Wire(encode(msg), JSON_ENCODING)


def from_wire(model: type[M], payload: bytes, attachment: bytes | None = None) -> M:
    """Validate a received payload (and attachment) as `model`; raise DecodeError if not."""
    if model is not CompressedImage or attachment is None:
        return decode(model, payload)
    if len(payload) > CompressedImage.MAX_BYTES:
        raise DecodeError(model, "oversize", f"{len(payload)} bytes > {CompressedImage.MAX_BYTES}")
    if len(attachment) > 4096:
        raise DecodeError(model, "invalid", "image attachment larger than 4096 bytes")
    try:
        header = ImageHeader.model_validate_json(attachment, strict=True)
    except ValidationError as err:
        raise DecodeError(model, "invalid", f"image header: {err.errors()[0]['msg']}") from None
    if not payload.startswith(_MAGIC[header.format]):
        raise DecodeError(model, "invalid", f"payload is not a {header.format} image")
    problem = image_problem(payload, header.format)
    if problem is not None:
        raise DecodeError(model, "invalid", problem)
    return CompressedImage.model_construct(  # type: ignore[return-value]
        seq=header.seq,
        timestamp=header.timestamp,
        frame_id=header.frame_id,
        format=header.format,
        data=payload,
    )
