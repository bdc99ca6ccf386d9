"""Image sizes read from a compressed image's header, before anything is decoded.

A PNG or JPEG of a few hundred kilobytes can claim 30000 x 30000 pixels and decode to gigabytes
(a decompression bomb); the header says so in its first bytes. :func:`compressed_size_px` reads
it: PNG, the IHDR chunk (width, height: big-endian u32 at bytes 16-23); JPEG, the first
start-of-frame marker (SOF0-SOF15 but DHT, JPG, DAC: height then width, big-endian u16).
:func:`check_compressed_size` refuses an image larger than a limit (the camera's advertised
size) before decoding, and any other format (OpenCV would decode BMP, TIFF, WebP, ... too).
"""

from __future__ import annotations

import struct

__all__ = ["ImageTooLarge", "check_compressed_size", "compressed_size_px"]

_PNG = b"\x89PNG\r\n\x1a\n"
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_STANDALONE = {0x01, *range(0xD0, 0xDA)}  # TEM, RSTn, SOI, EOI: no length field


class ImageTooLarge(ValueError):
    """A compressed image whose header claims more pixels than allowed (or no readable header)."""


def compressed_size_px(data: bytes) -> tuple[int, int] | None:
    """``(width_px, height_px)`` a PNG or JPEG header claims; None when ``data`` is neither, or its
    header is cut short."""
    if data[:8] == _PNG:
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        w, h = struct.unpack(">II", data[16:24])
        return w, h
    if data[:2] != b"\xff\xd8":
        return None
    i, n = 2, len(data)
    while i + 4 <= n:  # walk the markers (each segment's length skips its body: O(markers))
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _STANDALONE:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2:i + 4])
        if marker in _SOF:
            if i + 9 > n:
                return None
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        if marker == 0xDA or length < 2:  # start of scan before any frame header: damaged
            return None
        i += 2 + length
    return None


def check_compressed_size(data: bytes, max_width_px: int, max_height_px: int) -> tuple[int, int]:
    """``(width_px, height_px)`` of a PNG or JPEG no larger than the limits; ImageTooLarge
    (nothing decoded) otherwise."""
    size = compressed_size_px(data)
    if size is None:
        raise ImageTooLarge("not a PNG or JPEG with a readable header: not decoded")
    w, h = size
    if w > max_width_px or h > max_height_px or w == 0 or h == 0:
        raise ImageTooLarge(f"the header claims {w} x {h} px, more than the camera's {max_width_px} x "
                            f"{max_height_px} (or empty): not decoded")
    return w, h
