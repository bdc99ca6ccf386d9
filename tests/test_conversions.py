"""Conversions beside the schemas (issue #10): EdgeSites / Dots <-> the tracker's tracks, the arm
command's twist in and out, the image codec of the wire module; the one table of topics; services
built from a constructed scenario. Round trips, the degenerate cases (no line, every line lost, no
site on a valid line) and independent decoders (OpenCV's own imdecode, numpy's view of the bytes)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from catavs.errors import ShapeError
from catavs.pipeline.tracking import DotTracks, LineTracks
from catavs.recording import ROBOTS, pipeline_keys, sim_topics
from catavs.runtime.wire import decode, decode_image, encode, encode_image
from catavs.schemas import ArmCommandMessage, CompressedImage, Dots, EdgeSites, RawImage, Timestamp

HEAD = {"timestamp": Timestamp(sec=1, nsec=2), "step": 3, "phase": "run", "capture_ns": 5}


def _line_tracks(rng, k: int, lost: set[int]) -> LineTracks:
    sites = [rng.uniform(0, 640, (0 if i == 1 else int(rng.integers(1, 9)), 2)) for i in range(k)]
    n = rng.normal(size=(k, 3))
    valid = np.array([i not in lost for i in range(k)], bool)
    n[~valid] = np.nan
    status = np.array(["lost" if i in lost else ("recovered" if i == 2 else "tracked") for i in range(k)])
    return LineTracks(sites, n, valid, status)


@pytest.mark.parametrize("k,lost", [(0, set()), (1, set()), (4, {0, 3}), (3, {0, 1, 2})])
def test_edge_sites_round_trip_the_tracks(k, lost):
    rng = np.random.default_rng(10 + k)
    tracks = _line_tracks(rng, k, lost)
    msg = EdgeSites.from_tracks(tracks, **HEAD)
    assert msg.counts == tuple(len(p) for p in tracks.sites)
    assert all(v == 0.0 for i in lost for v in msg.n[3 * i:3 * i + 3])  # a lost line's normal is sent as 0
    again = EdgeSites.model_validate_json(msg.model_dump_json())  # through the wire's JSON
    back = LineTracks(*again.to_tracks())
    assert len(back.sites) == k
    for a, b in zip(back.sites, tracks.sites, strict=True):
        np.testing.assert_array_equal(a, b.reshape(-1, 2))
    np.testing.assert_array_equal(back.valid, tracks.valid)
    np.testing.assert_array_equal(back.n, tracks.n)  # NaN where lost, bit for bit elsewhere
    assert list(back.status) == list(tracks.status)
    assert (again.timestamp, again.step, again.phase, again.capture_ns) == tuple(HEAD.values())


@pytest.mark.parametrize("m", [0, 1, 5])
def test_dots_round_trip_the_tracks(m):
    rng = np.random.default_rng(m)
    found = np.arange(m) % 2 == 0
    centres = np.where(found[:, None], rng.uniform(0, 480, (m, 2)), np.nan)
    msg = Dots.from_tracks(DotTracks(centres, found), **HEAD)
    back = DotTracks(*Dots.model_validate_json(msg.model_dump_json()).to_tracks())
    np.testing.assert_array_equal(back.found, found)
    np.testing.assert_array_equal(back.centres, np.where(found[:, None], centres, 0.0))  # 0 where not found


def _command(**extra) -> dict:
    return {"timestamp": Timestamp(sec=0, nsec=0), "step": 7, "frame": "camera", "gain": 0.5, "saturated": False,
            "rank": 6, "condition_number": 3.0, **extra}


def test_the_arm_command_carries_its_twists_in_order():
    rng = np.random.default_rng(3)
    for _ in range(20):
        twist, applied = rng.normal(size=6), rng.normal(size=6)
        cmd = ArmCommandMessage.from_twist(twist, **_command())
        assert (cmd.v_x, cmd.v_y, cmd.v_z, cmd.w_x, cmd.w_y, cmd.w_z) == tuple(twist)  # (v, w) order
        assert np.isnan(cmd.applied_twist_vw()).all()  # the controller's command: nothing applied yet
        executed = ArmCommandMessage.model_validate_json(cmd.with_applied(applied).model_dump_json())
        np.testing.assert_array_equal(executed.twist_vw(), twist)
        np.testing.assert_array_equal(executed.applied_twist_vw(), applied)
        assert executed.applied_w_z == applied[5] and executed.step == 7
        both = ArmCommandMessage.from_twist(twist, applied, **_command())
        assert both == executed


@pytest.mark.parametrize("bad", [np.zeros(5), np.zeros((2, 6)), np.zeros(7)])
def test_a_twist_of_the_wrong_shape_is_refused(bad):
    with pytest.raises(ShapeError, match=r"shape \(6,\)"):
        ArmCommandMessage.from_twist(bad, **_command())
    with pytest.raises(ShapeError):
        ArmCommandMessage.from_twist(np.zeros(6), **_command()).with_applied(bad)


def _image(h=48, w=64) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return ((x * 3 + y * 5) % 256).astype(np.uint8)


@pytest.mark.parametrize("fmt", ["raw", "png"])
def test_the_image_codec_is_lossless_in_raw_and_png(fmt):
    img = _image()
    msg = encode_image(img, Timestamp(sec=0, nsec=9), fmt)
    assert isinstance(msg, RawImage if fmt == "raw" else CompressedImage)
    if fmt == "raw":  # numpy's own view of the bytes
        np.testing.assert_array_equal(np.frombuffer(msg.data, np.uint8).reshape(img.shape), img)
    else:  # OpenCV's decoder, not ours
        np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE), img)
    payload, encoding = encode(msg)  # and through the wire's binary form
    np.testing.assert_array_equal(decode_image(decode(payload, str(encoding), type(msg))), img)


def test_a_jpeg_decodes_as_opencv_decodes_it():
    img = _image()
    msg = encode_image(img, Timestamp(sec=0, nsec=0), "jpeg", jpeg_quality=80)
    assert msg.format == "jpeg" and msg.data[:2] == b"\xff\xd8"  # a JPEG's SOI marker
    ref = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(decode_image(msg), ref)


def test_decode_image_refuses_what_it_cannot_read():
    big = encode_image(_image(), Timestamp(sec=0, nsec=0), "raw")
    from catavs.image.header import ImageTooLarge

    with pytest.raises(ImageTooLarge):
        decode_image(big, (32, 32))
    with pytest.raises(ValueError, match="does not decode"):
        decode_image(CompressedImage(timestamp=Timestamp(sec=0, nsec=0), frame_id="camera", format="png",
                                     data=b"\x89PNG\r\n\x1a\n" + bytes(8)))  # a PNG's magic bytes, then nothing


@pytest.mark.parametrize("robot", ROBOTS)
def test_the_run_topics_come_from_the_one_table(robot):
    keys, sim = pipeline_keys(robot), sim_topics(robot)
    assert set(sim.as_dict().values()) <= set(vars(keys).values())
    assert sim.features == keys.controller_features and sim.command == keys.command
    from catavs.depth import depth_topic

    assert depth_topic(robot) == keys.depth == f"catavs/{robot}/controller/depth"
    with pytest.raises(ValueError, match="unknown robot"):
        pipeline_keys("drone")


def test_a_service_is_built_from_a_constructed_scenario():
    from catavs.scenario import load_scenario
    from catavs.services import REGISTRY

    sc = load_scenario("pioneer-para").model_copy(update={"name": "not-a-built-in-name"})
    tracker = REGISTRY.make_service("tracker", {}, scenario=sc)  # the params name no scenario: the object is used
    assert tracker.keys == pipeline_keys("pioneer")
    features = REGISTRY.make_service("features", {"seed": 4}, scenario=sc)
    assert features.outputs == [pipeline_keys("pioneer").estimate]
