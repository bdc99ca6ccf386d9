"""Hostile MCAP files (issue 12, item 7): a 102-byte file whose chunk claims 2**62 bytes crashed
``bag info`` with a MemoryError traceback; a zstd bomb made it use gigabytes; a zero-filled tail
(a power loss) was parsed record by record at ~0.3 MB/s. Now each is refused or reported in one
line, in bounded memory (each reader runs in its own process and its peak RSS is measured)."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest
import zstandard

from catavs.recording import RunRecorder
from catavs.schemas import Timestamp
from catavs.schemas.runtime import ServiceStatus

MAGIC = b"\x89MCAP0\r\n"
RSS_LIMIT_MB = 200

_PROBE = """
import json, sys, time
t = time.monotonic()
from catavs.errors import CatavsError
from catavs.recording import bag_info
try:
    out = {"info": bag_info(sys.argv[1])}
except CatavsError as err:
    out = {"error": str(err)}
hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM:")][0]  # peak RSS of this image
out["rss_mb"] = int(hwm.split()[1]) / 1024
out["s"] = time.monotonic() - t
print(json.dumps(out, default=str))
"""


def _info(path: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", _PROBE, str(path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    return json.loads(proc.stdout)


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(s: str) -> bytes:
    return struct.pack("<I", len(s)) + s.encode()


def _header() -> bytes:
    return _record(0x01, _string("") + _string("bomb"))


def _chunk(uncompressed_size: int, compression: str, records: bytes) -> bytes:
    body = struct.pack("<QQQI", 0, 0, uncompressed_size, 0) + _string(compression) + struct.pack("<Q", len(records))
    return _record(0x06, body + records)


def _footer() -> bytes:
    return _record(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def test_a_chunk_that_claims_2_62_bytes_is_refused(tmp_path):
    path = tmp_path / "claim.mcap"
    chunk = _chunk(2**62, "zstd", b"\x28\xb5\x2f\xfd" + bytes(8))
    path.write_bytes(MAGIC + _header() + chunk + _record(0x0F, b"\0" * 4) + _footer())
    out = _info(path)
    assert "claims 4611686018427387904 bytes" in out["error"] and out["rss_mb"] < RSS_LIMIT_MB, out
    print(f"2**62 claim ({path.stat().st_size} B): refused in {out['s']:.2f} s, peak RSS {out['rss_mb']:.0f} MB")


@pytest.mark.parametrize("finished", [True, False])
def test_a_zstd_bomb_is_refused_before_decompression(tmp_path, finished):
    cobj = zstandard.ZstdCompressor(level=19).compressobj(size=300 << 20)  # 300 MB of zeros, content size stated
    zeros = bytes(1 << 20)
    bomb = b"".join(cobj.compress(zeros) for _ in range(300)) + cobj.flush()
    path = tmp_path / "bomb.mcap"
    # the chunk lies about its size (1 kB); the zstd frame says 300 MB
    path.write_bytes(MAGIC + _header() + _chunk(1024, "zstd", bomb) + (_record(0x0F, b"\0" * 4) + _footer()
                                                                        if finished else b""))
    out = _info(path)
    assert "decompression bomb" in out["error"] and out["rss_mb"] < RSS_LIMIT_MB, out
    print(f"zstd bomb ({len(bomb)} B -> 300 MB, finished={finished}): refused in {out['s']:.2f} s, "
          f"peak RSS {out['rss_mb']:.0f} MB")


def test_a_zero_filled_tail_is_detected_fast(tmp_path):
    path = tmp_path / "powerloss.mcap"
    rec = RunRecorder(path, created_by="test", chunk_size=4096)
    rec.__enter__()
    for i in range(200):
        rec.write("catavs/test/status", ServiceStatus(name="x", counters={"i": i}, state="running"),
                  Timestamp.from_ns(i).to_ns())
    rec.flush()  # (written through, no user-space buffer) what reached the disk before the power went;
    # then the file system's zeros
    size = path.stat().st_size
    with open(path, "ab") as f:
        f.write(bytes(64 << 20))
    out = _info(path)
    assert out["info"]["messages"] == 200 and out["info"]["zero_tail_bytes"] == path.stat().st_size - size
    assert out["rss_mb"] < RSS_LIMIT_MB
    print(f"64 MB zero tail: detected in {out['s']:.2f} s, peak RSS {out['rss_mb']:.0f} MB")
