"""Hostile input on the receive path (issue 12, item 2): a crafted image whose JSON header nests
100,000 levels raised RecursionError in the decoder, which killed the tracker's receive thread
while its liveliness token still said "running". Now every decoder failure is a counted drop, the
loop goes on, and a receive thread that dies anyway takes its service down (non-zero exit)."""

from __future__ import annotations

import threading

import pytest

from catavs.errors import CatavsError
from catavs.runtime import service as service_mod
from catavs.runtime.router import RouterProcess
from catavs.runtime.service import Service, _classes, _Runner, run_service
from catavs.runtime.wire import DecodeError, decode, encode
from catavs.schemas import FrameInfo, RawImage, Timestamp
from catavs.services import make_service
from tests.test_malformed import _Handler, _Sample, _Session

TS = Timestamp.from_ns(0)
IMAGE = RawImage(timestamp=TS, frame_id="camera", width=4, height=2, encoding="mono8", step=4, data=bytes(8))


def _binary(header: bytes, data: bytes = bytes(8)) -> bytes:
    return len(header).to_bytes(4, "little") + header + data


def _nested(depth: int = 100_000) -> bytes:
    return _binary(b"[" * depth + b"]" * depth)


def test_a_nested_header_is_a_counted_drop_not_a_crash():
    _, enc = encode(IMAGE)
    with pytest.raises(DecodeError) as err:
        decode(_nested(), str(enc), RawImage)
    assert err.value.reason == "too_deep"


def test_a_lone_surrogate_in_a_header_is_refused():
    payload, enc = encode(IMAGE)
    n = int.from_bytes(payload[:4], "little")
    header = payload[4:4 + n].replace(b'"camera"', b'"\\ud800"')
    with pytest.raises(DecodeError) as err:
        decode(_binary(header), str(enc), RawImage)
    assert err.value.reason == "bad_utf8"


def test_the_tracker_drops_the_nested_image_and_goes_on():
    tracker = make_service("tracker", {"scenario": "arm-eye-in-hand"})
    handled = []
    handle = tracker.handle
    tracker.handle = lambda key, m: (handled.append(type(m).__name__), handle(key, m))[1]
    runner = _Runner(tracker, _Session())
    key, spec = tracker.inputs[0]
    payload, enc = encode(IMAGE)
    fp, fe = encode(FrameInfo(timestamp=TS, step=0, phase="run"))
    samples = [_Sample(key, _nested(), str(enc)), _Sample(key, fp, str(fe)), _Sample(key, payload, str(enc))]
    runner.receive(_Handler(samples), _classes(spec))  # returns only when the samples run out
    c = runner.counters
    assert c["received"] == 3
    assert c["dropped.too_deep"] == 1
    assert handled == ["FrameInfo", "RawImage"]  # the loop went on after the bomb
    assert c["dropped"] + len(handled) - c["dropped.handler_error"] == 3


def test_an_exception_from_any_decoder_is_counted(monkeypatch):
    runner = _Runner(make_service("tracker", {"scenario": "arm-eye-in-hand"}), _Session())
    key, spec = runner.service.inputs[0]

    def broken(*_a, **_k):
        raise OverflowError("a decoder bug")

    monkeypatch.setattr(service_mod, "decode_any", broken)
    payload, enc = encode(IMAGE)
    runner.receive(_Handler([_Sample(key, payload, str(enc))] * 3), _classes(spec))
    assert runner.counters["dropped.decoder_error"] == 3


class _Echo(Service):
    name = "echo"
    inputs = [("catavs/test/in", FrameInfo)]

    def handle(self, key, message):
        return []


def test_a_dead_receive_thread_takes_the_service_down(monkeypatch):
    def dies(self, handler, classes):
        raise RuntimeError("receive thread bug")

    monkeypatch.setattr(_Runner, "receive", dies)
    stop = threading.Event()
    result: dict = {}

    def run():
        try:
            run_service(_Echo(), router.port, stop, status_period_s=0.05)
        except CatavsError as exc:
            result["error"] = str(exc)

    with RouterProcess() as router:
        t = threading.Thread(target=run, daemon=True)
        t.start()
        t.join(60)
        stop.set()
        t.join(10)
    assert "receive thread bug" in result.get("error", ""), result


def _png_bomb(w: int = 20000, h: int = 20000) -> bytes:
    """A valid grayscale PNG of w x h zeros: ~0.4 MB on the wire, w * h bytes decoded."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    z = zlib.compressobj(9)
    rows = bytes(w + 1) * 100  # filter byte 0 + a row of zeros, 100 rows at a time
    idat = b"".join(z.compress(rows) for _ in range(h // 100)) + z.flush()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", idat) + chunk(b"IEND", b""))


def test_image_sizes_are_read_from_headers_as_opencv_writes_them():
    import cv2
    import numpy as np

    from catavs.image.header import compressed_size_px

    rng = np.random.default_rng(0)
    for w, h in [(1, 1), (640, 480), (17, 301), (4000, 3)]:
        img = rng.integers(0, 255, (h, w), dtype=np.uint8)
        for ext in (".png", ".jpg"):
            ok, buf = cv2.imencode(ext, img)
            assert ok and compressed_size_px(buf.tobytes()) == (w, h), (ext, w, h)
    assert compressed_size_px(b"BM" + bytes(100)) is None  # BMP: not ours to decode


def test_a_png_bomb_is_refused_from_its_header_and_the_loop_goes_on(monkeypatch):
    import cv2
    import numpy as np

    from catavs.schemas import CompressedImage

    tracker = make_service("tracker", {"scenario": "arm-eye-in-hand"})
    decoded = []
    real = cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda *a: (decoded.append(1), real(*a))[1])
    runner = _Runner(tracker, _Session())
    key, spec = tracker.inputs[0]
    bomb = CompressedImage(timestamp=TS, frame_id="camera", format="png", data=_png_bomb())
    ok, buf = cv2.imencode(".png", np.zeros((480, 640), np.uint8))
    small = CompressedImage(timestamp=TS, frame_id="camera", format="png", data=buf.tobytes())
    samples = [_Sample(key, encode(bomb)[0], str(encode(bomb)[1])) for _ in range(3)]
    samples.append(_Sample(key, encode(small)[0], str(encode(small)[1])))
    runner.receive(_Handler(samples), _classes(spec))
    c = runner.counters
    assert c["dropped.too_large"] == 3
    assert len(decoded) == 1  # only the camera-sized image was decoded


def test_an_oversized_payload_is_dropped_before_decoding(monkeypatch):
    from catavs.runtime.service import MAX_JSON_BYTES

    runner = _Runner(make_service("tracker", {"scenario": "arm-eye-in-hand"}), _Session())
    key, spec = runner.service.inputs[0]
    decoded = []
    real = service_mod.decode_any
    monkeypatch.setattr(service_mod, "decode_any", lambda *a: (decoded.append(1), real(*a))[1])
    fp, fe = encode(FrameInfo(timestamp=TS, step=0, phase="run"))
    huge = b'{"a": "' + b"x" * (64 * 1024 * 1024) + b'"}'
    runner.receive(_Handler([_Sample(key, huge, str(fe)), _Sample(key, fp, str(fe))]), _classes(spec))
    assert runner.counters["dropped.too_large"] == 1 and len(decoded) == 1
    assert MAX_JSON_BYTES < len(huge)
