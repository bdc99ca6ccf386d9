"""The wire format of catavs messages on Zenoh.

A message travels as its JSON (``model.model_dump_json()``, UTF-8), and the sample's Zenoh
``encoding`` names its schema: ``application/json;<SCHEMA_NAME>/<VERSION>``, e.g.
``application/json;catavs.Features/1``.

Images are the exception, for latency: base64 in JSON costs ~3 ms and 1.33x the bytes of a VGA
frame. A message class with a ``BINARY_FIELD`` (``foxglove.RawImage``, ``foxglove.CompressedImage``:
``data``) travels as ``application/octet-stream;<SCHEMA_NAME>/<VERSION>`` with the payload
``<u32 little-endian header length> <header: the JSON of every other field> <the raw bytes>``:
one copy, no base64. The recorder stores it as the usual JSON (base64 ``data``, which Foxglove
reads), and replay sends it back in this form, so a recording replays to the same messages.

The image codec: :func:`encode_image` makes the message of a grey image (raw mono8, JPEG, PNG),
:func:`decode_image` the grey image of a message (mono8, bgr8, rgb8, JPEG, PNG).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable

import numpy as np
import zenoh
from pydantic import ValidationError

from catavs.errors import CatavsError, validation_reason
from catavs.schemas.base import Message, Timestamp
from catavs.schemas.runtime import CompressedImage, RawImage

__all__ = ["DecodeError", "decode", "decode_any", "decode_image", "encode", "encode_image", "parse_encoding",
           "schema_tag"]

_LEN = struct.Struct("<I")
JSON, BINARY = "application/json", "application/octet-stream"


def schema_tag(cls: type[Message]) -> str:
    """``<SCHEMA_NAME>/<SCHEMA_VERSION>``, the schema part of the Zenoh encoding."""
    return f"{cls.SCHEMA_NAME}/{cls.SCHEMA_VERSION}"


#: Per message class: its binary field (or None) and its Zenoh encoding, looked up once (a missing
#: class attribute of a pydantic model costs ~5-10 us through the metaclass's ``__getattr__``).
_PER_CLASS: dict[type, tuple[str | None, zenoh.Encoding]] = {}
#: Parsed encodings (:func:`parse_encoding`), at most ``_MAX_PARSED`` (the few a run uses).
_PARSED: dict[str, tuple[str, str | None]] = {}
_MAX_PARSED = 256


def _class_wire(cls: type[Message]) -> tuple[str | None, zenoh.Encoding]:
    """``(binary field or None, Zenoh encoding)`` of ``cls``, cached."""
    found = _PER_CLASS.get(cls)
    if found is None:
        field = getattr(cls, "BINARY_FIELD", None)
        mime = zenoh.Encoding.APPLICATION_JSON if field is None else zenoh.Encoding.APPLICATION_OCTET_STREAM
        found = _PER_CLASS[cls] = (field, mime.with_schema(schema_tag(cls)))
    return found


def _binary_field(cls: type[Message]) -> str | None:
    return _class_wire(cls)[0]


def encode(message: Message) -> tuple[bytes, zenoh.Encoding]:
    """Payload bytes and Zenoh encoding of ``message`` (see the module docstring)."""
    field, encoding = _class_wire(type(message))
    if field is None:
        return message.model_dump_json().encode("utf-8"), encoding
    header = message.model_dump_json(exclude={field}).encode("utf-8")
    return _LEN.pack(len(header)) + header + getattr(message, field), encoding


def parse_encoding(encoding: str) -> tuple[str, str | None]:
    """Split ``"application/json;catavs.Features/1"`` into ``("application/json",
    "catavs.Features/1")``; the schema part is None when absent."""
    found = _PARSED.get(encoding) if type(encoding) is str else None
    if found is None:
        mime, sep, schema = str(encoding).partition(";")
        found = mime, (schema if sep and schema else None)
        if type(encoding) is str and len(_PARSED) < _MAX_PARSED:
            _PARSED[encoding] = found
    return found


class DecodeError(ValueError):
    """A sample that does not decode; ``reason`` is its drop counter name."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def decode(payload: bytes, encoding: str, cls: type[Message]) -> Message:
    """The ``cls`` message a sample carries; DecodeError (with its drop reason) otherwise."""
    return decode_any(payload, encoding, (cls,))


def by_schema_tag(classes: Iterable[type[Message]]) -> dict[str, type[Message]]:
    """``{schema_tag(cls): cls}``, what :func:`decode_any` looks classes up in."""
    return {schema_tag(c): c for c in classes}


def decode_any(payload: bytes, encoding: str, classes: Iterable[type[Message]] | dict[str, type[Message]]) -> Message:
    """The message a sample carries, of the class among ``classes`` (or a :func:`by_schema_tag`
    mapping, built once per subscription) its encoding names; DecodeError (with its drop reason:
    see :mod:`catavs.runtime.service`) otherwise."""
    try:
        return _decode_any(payload, encoding, classes)
    except DecodeError:
        raise
    except RecursionError:
        raise DecodeError("too_deep", "nested beyond the decoder's recursion limit") from None
    except MemoryError:
        raise DecodeError("too_large", f"{len(payload)} bytes: out of memory while decoding") from None
    except Exception as exc:  # whatever else a decoder raises: the sample is dropped, never the thread
        raise DecodeError("decoder_error", f"{type(exc).__name__}: {exc}") from None


def _check_utf8(header: dict) -> None:
    """DecodeError ``bad_utf8`` when a string of ``header`` holds a lone surrogate (JSON ``\\ud800``
    escapes decode to one; it cannot be written back as UTF-8)."""
    try:
        json.dumps(header, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError as exc:
        raise DecodeError("bad_utf8", f"header: a string is not valid UTF-8 ({exc.reason})") from None


def _decode_any(payload: bytes, encoding: str, classes) -> Message:
    mime, schema = parse_encoding(encoding)
    by_tag = classes if isinstance(classes, dict) else by_schema_tag(classes)
    cls = by_tag.get(schema or "")
    if cls is None:
        raise DecodeError("wrong_schema", f"encoding {encoding!r}, expected schema {' or '.join(sorted(by_tag))}")
    field = _binary_field(cls)
    try:
        if mime == JSON:
            return cls.model_validate_json(payload)
        if mime == BINARY and field is not None:
            if len(payload) < _LEN.size:
                raise DecodeError("bad_binary", f"{len(payload)} bytes: shorter than the header length")
            (n,) = _LEN.unpack_from(payload)
            if _LEN.size + n > len(payload):
                raise DecodeError("bad_binary", f"header of {n} bytes in a {len(payload)}-byte payload")
            try:
                header = json.loads(payload[_LEN.size:_LEN.size + n])
            except (ValueError, UnicodeDecodeError) as exc:
                raise DecodeError("bad_json", f"header: {exc}") from None
            if not isinstance(header, dict) or field in header:
                raise DecodeError("invalid", f"header must be a JSON object without {field!r}")
            _check_utf8(header)
            header[field] = payload[_LEN.size + n:]
            return cls.model_validate(header)
    except ValidationError as exc:
        raise DecodeError(*validation_reason(exc)) from None
    raise DecodeError("wrong_schema", f"encoding {encoding!r}: {cls.SCHEMA_NAME} does not travel as {mime}")


def encode_image(image: np.ndarray, stamp: Timestamp, fmt: str = "raw", jpeg_quality: int = 90,
                 frame_id: str = "camera") -> RawImage | CompressedImage:
    """The message of a (H, W) uint8 grey image: ``fmt`` "raw" (a mono8 RawImage), "jpeg" (at
    ``jpeg_quality``) or "png" (compression level 1) CompressedImage; CatavsError when OpenCV
    cannot encode it. :func:`decode_image` reads it back."""
    if fmt == "raw":
        h, w = image.shape
        return RawImage(timestamp=stamp, frame_id=frame_id, width=w, height=h, encoding="mono8", step=w,
                        data=np.ascontiguousarray(image).tobytes())
    import cv2

    jpeg = fmt == "jpeg"
    args = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if jpeg else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, buf = cv2.imencode("." + ("jpg" if jpeg else "png"), image, args)
    if not ok:
        raise CatavsError(f"cannot encode a {fmt} image")
    return CompressedImage(timestamp=stamp, frame_id=frame_id, format=fmt, data=buf.tobytes())


def decode_image(message, max_size_px: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) uint8 of a RawImage (mono8, bgr8, rgb8) or CompressedImage message. ``max_size_px``
    (width, height): a larger image is refused before decoding
    (:class:`catavs.image.header.ImageTooLarge`; PNG/JPEG sizes read from their headers)."""
    import cv2

    from catavs.image.header import ImageTooLarge, check_compressed_size

    if max_size_px is not None and not isinstance(message, CompressedImage) and (
            message.width > max_size_px[0] or message.height > max_size_px[1]):
        raise ImageTooLarge(f"{message.width} x {message.height} px, more than the camera's "
                            f"{max_size_px[0]} x {max_size_px[1]}")
    if isinstance(message, CompressedImage):
        if max_size_px is not None:
            check_compressed_size(message.data, *max_size_px)
        img = cv2.imdecode(np.frombuffer(message.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f"the {message.format} image does not decode")
        return img
    channels = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3}.get(message.encoding)
    if channels is None:
        raise ValueError(f"image encoding {message.encoding!r}: the tracker reads mono8, bgr8 or rgb8")
    rows = np.frombuffer(message.data, np.uint8).reshape(message.height, message.step)
    img = rows[:, : message.width * channels].reshape(message.height, message.width, channels)
    if channels == 1:
        return img[..., 0]
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if message.encoding == "bgr8" else cv2.COLOR_RGB2GRAY)
