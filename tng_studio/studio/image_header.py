"""The format and pixel size of a PNG or JPEG, read from its header without decoding it: a picture's
pixel count is checked before any decoder allocates memory for it (a small file can decode to gigabytes)."""

from __future__ import annotations

import struct
from typing import Literal

from tng_studio.errors import UsageError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers carry the size; C4 (Huffman tables), C8 (reserved) and CC (arithmetic
# coding) share the range but are not frames.
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def image_header(content: bytes, what: str, fix: str) -> tuple[Literal["PNG", "JPEG"], int, int]:
    """(format, width, height) in pixels of a PNG or JPEG; UsageError naming ``what`` and ending with ``fix`` if the header is not one."""
    if content.startswith(PNG_SIGNATURE):
        if len(content) >= 24 and content[12:16] == b"IHDR":
            w, h = struct.unpack(">II", content[16:24])
            return "PNG", int(w), int(h)
        raise UsageError(f"{what} is a PNG whose header is cut short or damaged; {fix}")
    if content.startswith(b"\xff\xd8"):
        return "JPEG", *_jpeg_size(content, what, fix)
    raise UsageError(f"{what} is not an image (its first bytes are neither PNG nor JPEG); {fix}")


def _jpeg_size(content: bytes, what: str, fix: str) -> tuple[int, int]:
    i = 2
    while i + 4 <= len(content):
        if content[i] != 0xFF:
            break
        marker = content[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", content[i + 2 : i + 4])
        if marker in _SOF_MARKERS and i + 9 <= len(content):
            h, w = struct.unpack(">HH", content[i + 5 : i + 9])
            return int(w), int(h)
        i += 2 + length
    raise UsageError(f"{what} is a JPEG without a readable frame header (cut short or damaged); {fix}")
