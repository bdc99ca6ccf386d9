"""Every subscriber of every service fed thousands of malformed messages (Hypothesis): nothing
crashes, every sample is either handled or dropped and counted by reason, and the service still
works afterwards. The samples go through the real receive path of
:func:`catavs.runtime.service.run_service` (decode, handle, publish), with a stand-in session."""

from __future__ import annotations

import json
import math

import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from catavs.runtime.service import _classes, _Runner
from catavs.runtime.wire import encode
from catavs.schemas import (
    ArmCommandMessage,
    ControllerStatus,
    EdgeSites,
    FeatureEstimate,
    FrameInfo,
    RawImage,
    Timestamp,
    View,
)
from catavs.schemas.sim import Pose, Quaternion, Vector3
from catavs.services import make_service


class _Pub:
    def __init__(self, sent: list) -> None:
        self.sent = sent

    def put(self, payload, encoding=None) -> None:
        self.sent.append((payload, encoding))


class _Session:
    def __init__(self) -> None:
        self.sent: list = []

    def declare_publisher(self, key, **_):
        return _Pub(self.sent)


class _Sample:
    def __init__(self, key: str, payload: bytes, encoding: str) -> None:
        self.key_expr, self._payload, self.encoding = key, payload, encoding

    @property
    def payload(self):
        return self

    def to_bytes(self) -> bytes:
        return self._payload


class _Handler:
    def __init__(self, samples) -> None:
        self.samples = list(samples)

    def recv(self):
        if not self.samples:
            raise zenoh.ZError("undeclared")  # what ends a receive thread
        return self.samples.pop(0)


TS = Timestamp.from_ns(0)
VALID = {  # one valid message per input class the services take
    "view": View(timestamp=TS, step=0, phase="run", T_camera_scene=Pose(
        position=Vector3(x=0.0, y=0.0, z=0.5), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))),
    "frame": FrameInfo(timestamp=TS, step=0, phase="run"),
    "image": RawImage(timestamp=TS, frame_id="camera", width=4, height=2, encoding="mono8", step=4, data=bytes(8)),
    "sites": EdgeSites(timestamp=TS, step=0, phase="run", counts=[2], u_px=[1.0, 2.0], v_px=[1.0, 2.0],
                       n=[0.0, 0.0, 1.0], valid=[True], status=["tracked"]),
    "estimate": FeatureEstimate(timestamp=TS, step=0, phase="run", s=[0.1, 0.2] * 4, covariance=(), valid=[True] * 4),
    "command": ArmCommandMessage(timestamp=TS, step=0, frame="camera", v_x=0.0, v_y=0.0, v_z=0.0, w_x=0.0, w_y=0.0,
                                 w_z=0.0, gain=0.1, saturated=False, rank=6, condition_number=1.0),
    "status": ControllerStatus(timestamp=TS, step=0, phase="run", mode="servo", error_norm=0.1, gain=0.1,
                               converged=False, status="x"),
}

SERVICES = {  # kind -> (params, the valid messages it subscribes to)
    "camera": ({}, ["view"]),
    "tracker": ({}, ["frame", "image"]),
    "features": ({}, ["sites"]),
    "controller-arm": ({"s_star": "scenario", "on_loss": "hold"}, ["estimate"]),
    "controller-pioneer": ({"scenario": "pioneer-para", "s_star": "scenario", "on_loss": "hold"}, ["estimate"]),
    "simulator": ({"mode": "realtime"}, ["command", "status"]),
}

json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
                           lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
                           max_leaves=10)


@st.composite
def malformed(draw, valid_names):
    """(payload, encoding, reason it must be dropped for, or None when it may be valid)."""
    msg = VALID[draw(st.sampled_from(valid_names))]
    payload, enc = encode(msg)
    enc = str(enc)
    kind = draw(st.sampled_from(["bytes", "json", "mutate", "extra", "nan", "schema", "truncate"]))
    binary = enc.startswith("application/octet-stream")
    if kind == "bytes":
        return draw(st.binary(max_size=64)), enc, None
    if kind == "json":
        return json.dumps(draw(json_values)).encode(), enc, None
    if kind == "schema":
        return payload, draw(st.sampled_from(["", "application/json", "application/json;catavs.Nope/1",
                                              enc.rsplit("/", 1)[0] + "/99"])), "wrong_schema"
    if kind == "truncate":
        cut = draw(st.integers(0, max(0, len(payload) - 1)))
        return payload[:cut], enc, ("bad_binary" if binary and cut >= 4 else None)
    header = json.loads(payload[4:4 + int.from_bytes(payload[:4], "little")] if binary else payload)
    key = draw(st.sampled_from(sorted(header)))
    if kind == "extra":
        header["not_a_field"] = draw(json_values)
        reason = "extra_field"
    elif kind == "nan":
        floats = [k for k, v in header.items() if isinstance(v, float)]
        if not floats:
            return payload, enc, None
        header[draw(st.sampled_from(floats))] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        reason = "not_finite"
    else:  # mutate: a field gone or replaced by anything
        if draw(st.booleans()):
            del header[key]
        else:
            header[key] = draw(json_values)
        reason = None
    body = json.dumps(header).encode()
    if binary:
        data = payload[4 + int.from_bytes(payload[:4], "little"):]
        body = len(body).to_bytes(4, "little") + body + data
    return body, enc, reason


@pytest.mark.parametrize("kind", sorted(SERVICES))
def test_a_service_survives_thousands_of_malformed_messages(kind):
    params, names = SERVICES[kind]
    service = make_service(kind, {"scenario": "arm-eye-in-hand", **params})
    handled = [0]
    handle = service.handle

    def counting_handle(key, message):
        out = handle(key, message)
        handled[0] += 1
        return out

    service.handle = counting_handle
    runner = _Runner(service, _Session())
    key, spec = service.inputs[0]
    totals = {"n": 0, "reasons": {}}

    @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(st.lists(malformed(names), min_size=20, max_size=60))
    def feed(samples):
        runner.receive(_Handler(_Sample(key, p, e) for p, e, _ in samples), _classes(spec))
        totals["n"] += len(samples)
        for _, _, reason in samples:
            if reason is not None:
                totals["reasons"][reason] = totals["reasons"].get(reason, 0) + 1

    feed()
    c = runner.counters
    assert totals["n"] >= 1000
    assert c["received"] == totals["n"]
    assert c["dropped"] + handled[0] == c["received"]  # nothing lost silently
    for reason, n in totals["reasons"].items():
        assert c[f"dropped.{reason}"] >= n, (reason, n, dict(c))
    assert sum(v for k, v in c.items() if k.startswith("dropped.")) == c["dropped"]
    # still alive: a valid message still decodes and reaches the service (which may refuse it out of context:
    # a tracker image before any initialisation is a handler error, counted)
    decode_drops = c["dropped"] - c["dropped.handler_error"]
    before = handled[0] + c["dropped.handler_error"]
    p, e = encode(VALID[names[0]])
    runner.receive(_Handler([_Sample(key, p, str(e))]), _classes(spec))
    assert c["dropped"] - c["dropped.handler_error"] == decode_drops
    assert handled[0] + c["dropped.handler_error"] == before + 1
