"""The attachment rmw_zenoh puts on every sample (Zenoh 1.x builds; ros2/rmw_zenoh
``docs/design.md``, "Publishers"): sequence number (int64, little endian), source timestamp
(int64 ns since the UNIX epoch, little endian), one byte holding the GID's length (16), the
16-byte publisher GID. A subscriber drops a sample without it."""

from __future__ import annotations

import struct
from dataclasses import dataclass

from catavs.errors import CatavsError

__all__ = ["ATTACHMENT_SIZE", "Attachment", "decode_attachment", "encode_attachment"]

GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
_HEAD = struct.Struct("<qqB")


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


def encode_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The 33 bytes of an attachment."""
    gid = bytes(gid)
    if len(gid) != GID_SIZE:
        raise CatavsError(f"a publisher GID has {GID_SIZE} bytes, not {len(gid)}")
    return _HEAD.pack(int(sequence_number), int(source_timestamp_ns), GID_SIZE) + gid


def decode_attachment(data: bytes) -> Attachment:
    """The attachment in ``data``; CatavsError when it is not one (wrong size or GID length)."""
    data = bytes(data)
    if len(data) != ATTACHMENT_SIZE:
        raise CatavsError(f"an rmw_zenoh attachment has {ATTACHMENT_SIZE} bytes, not {len(data)}")
    seq, stamp, n = _HEAD.unpack_from(data)
    if n != GID_SIZE:
        raise CatavsError(f"attachment GID length {n}, expected {GID_SIZE}")
    return Attachment(seq, stamp, data[_HEAD.size:])
