"""Image headers read without decoding: what size an image says it is.

A camera message whose header is missing or declares more than a camera gives is
refused where it is received, before any decoder allocates for it: a 632-byte JPEG
can declare 12000x12000 pixels and cost seconds and most of a gigabyte to decode.
Cameras here give 480x640 (gripper) and 480x1280 (the head panorama).
"""

from __future__ import annotations

MAX_SIDE = 4096
MAX_PIXELS = 4096 * 2048

# JPEG frame-header markers (SOF0..SOF15 less DHT, JPG, DAC) and markers without a length
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_STANDALONE = {0x01, *range(0xD0, 0xD8)}
_PNG = b"\x89PNG\r\n\x1a\n"


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) from a JPEG's frame header; None if there is none.

    Walks the marker segments as libjpeg does: any number of 0xFF fill bytes may come
    before a marker, so they are skipped, not taken for the end of the walk."""
    n = len(data)
    if n < 4 or data[0] != 0xFF or data[1] != 0xD8:
        return None
    i = 2
    while i < n:
        if data[i] != 0xFF:
            return None
        while i < n and data[i] == 0xFF:  # fill bytes
            i += 1
        if i >= n:
            return None
        marker = data[i]
        i += 1
        if marker in _STANDALONE:
            continue
        if marker in (0xD9, 0xDA):  # end of image, or scan data before any frame header
            return None
        if i + 2 > n:
            return None
        length = int.from_bytes(data[i : i + 2], "big")
        if marker in _SOF:
            if i + 7 > n:
                return None
            return int.from_bytes(data[i + 3 : i + 5], "big"), int.from_bytes(
                data[i + 5 : i + 7], "big"
            )
        if length < 2:
            return None
        i += length
    return None


def png_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) from a PNG's IHDR chunk; None if there is none."""
    if len(data) < 24 or not data.startswith(_PNG) or data[12:16] != b"IHDR":
        return None
    return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")


def image_problem(data: bytes, fmt: str) -> str | None:
    """Why an image must be refused before decoding, or None if its header is fine."""
    size = jpeg_size(data) if fmt == "jpeg" else png_size(data) if fmt == "png" else None
    if size is None:
        return f"not a {fmt} image with a readable size header"
    h, w = size
    if min(h, w) < 1 or max(h, w) > MAX_SIDE or h * w > MAX_PIXELS:
        return f"a {w}x{h} image is refused (at most {MAX_SIDE} a side, {MAX_PIXELS} pixels)"
    return None
