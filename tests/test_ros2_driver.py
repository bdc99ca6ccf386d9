"""The ROS 2 driver (simulator service, ``driver: ros2``) against the simulator presenting itself
as a ROS 2 robot (``ros2-robot``), on a loopback router: commands reach the robot as joint
velocities (through the arm model's Jacobian) and TwistStamped, the robot's JointState moves the
driver's model, and when the controller's commands stop the watchdog publishes a zero command and
a Watchdog message, the robot standing still within 250 ms of the last command (asserted on the
stamps the messages carry: the controller's send stamps, the attachments' source timestamps and
the JointState header stamps)."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
import zenoh

from catavs.errors import CatavsError
from catavs.ros2 import messages as M
from catavs.ros2.attachment import decode_attachment
from catavs.runtime.config import zenoh_config
from catavs.runtime.router import RouterProcess
from catavs.runtime.service import decode, encode, run_service
from catavs.schemas import ArmCommandMessage, PioneerCommandMessage, Timestamp, View, Watchdog
from catavs.services import make_service, parse_params
from catavs.services.ros2_driver import odometry_from_world, world_from_odometry

TIMEOUT_S = 30.0


def test_odometry_composes_with_the_start_pose():
    rng = np.random.default_rng(4)
    for _ in range(200):
        start = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi])
        state = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi])
        odo = odometry_from_world(start, state)
        back = world_from_odometry(start, *odo)
        np.testing.assert_allclose(back[:2], state[:2], atol=1e-12)
        assert abs(np.angle(np.exp(1j * (back[2] - state[2])))) < 1e-12
    np.testing.assert_allclose(world_from_odometry([1.0, 2.0, np.pi / 2], 1.0, 0.0, 0.0), [1.0, 3.0, np.pi / 2])


@pytest.mark.parametrize(("params", "match"), [
    ({"driver": "ros2"}, "driver ros2 runs in real time"),
    ({"driver": "ros2", "mode": "realtime", "ros2": {"connect": ["tcp/0.0.0.0:7447"]}}, "wildcard"),
    ({"driver": "ros2", "mode": "realtime", "ros2": {"connect": ["udp/robot:7447"]}}, "protocol 'udp'"),
    ({"driver": "ros2", "mode": "realtime", "ros2": {"namespace": "ur"}}, "ROS namespace"),
    ({"driver": "ros2", "mode": "realtime", "ros2": {"command_topic": "bad topic"}}, "ROS topic"),
    ({"driver": "ros2", "mode": "realtime", "ros2": {"domain_id": 999}}, "domain_id"),
])
def test_bad_driver_parameters_are_one_line_errors(params, match):
    with pytest.raises(CatavsError, match=match) as exc:
        parse_params("simulator", params)
    assert "\n" not in str(exc.value)


def test_real_addresses_are_accepted_as_parameters():
    p = parse_params("simulator", {"driver": "ros2", "mode": "realtime",
                                   "ros2": {"connect": ["tcp/192.168.1.10:7447", "tls/[fd00::2]:7447",
                                                        "quic/ur10e.lab.example:7447"], "namespace": "/ur"}})
    assert p.ros2.connect[1] == "tls/[fd00::2]:7447" and p.ros2.namespace == "/ur"


@contextmanager
def _running(service, port):
    stop = threading.Event()
    for obj in (service, getattr(service, "driver", None)):
        if hasattr(obj, "router_port"):
            obj.router_port = port
    thread = threading.Thread(target=run_service, args=(service, port, stop), daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(TIMEOUT_S)
        assert not thread.is_alive()


def _arm_cmd(step: int, stamp_ns: int, v: float) -> ArmCommandMessage:
    return ArmCommandMessage(timestamp=Timestamp.from_ns(stamp_ns), step=step, frame="camera", v_x=v, v_y=0.0,
                             v_z=0.0, w_x=0.0, w_y=0.0, w_z=0.02, gain=0.5, saturated=False, rank=6,
                             condition_number=10.0)


def _spy(session, key_expr):
    return session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(100_000))


def _drain(sub) -> list:
    out = []
    while (s := sub.try_recv()) is not None:
        out.append(s)
    return out


def _controller_until(session, keys, n_commands: int, make_cmd):
    """Answer the driver's views with a command for their step, ``n_commands`` times; returns the
    send stamps (wall clock ns)."""
    views = _spy(session, keys.view)
    pub = session.declare_publisher(keys.controller_command, congestion_control=zenoh.CongestionControl.BLOCK)
    sent, deadline = [], time.monotonic() + TIMEOUT_S
    while len(sent) < n_commands:
        assert time.monotonic() < deadline, "no views from the driver"
        sample = views.recv()
        view = decode(sample.payload.to_bytes(), str(sample.encoding), View)
        if view.phase != "run":
            continue
        now = time.time_ns()
        payload, enc = encode(make_cmd(view.step, now))
        pub.put(payload, encoding=enc)
        sent.append(now)
    views.undeclare()
    return sent


def test_arm_through_ros2_and_the_watchdog_stops_it_within_250_ms():
    timeout_s = 0.1  # the stop comes within the timeout + one control period (40 ms) + the robot's tick
    with RouterProcess(timeout_s=TIMEOUT_S) as router, \
            zenoh.open(zenoh_config("client", connect=[router.endpoint])) as spy:
        robot = make_service("ros2-robot", {"scenario": "arm-eye-in-hand"})
        driver = make_service("simulator", {"scenario": "arm-eye-in-hand", "mode": "realtime", "driver": "ros2",
                                            "teach_frames": 0, "command_timeout_s": timeout_s,
                                            "wait_for": ["ros2-robot"]})
        keys = driver.keys
        qd_sub = _spy(spy, "0/forward_velocity_controller/commands/std_msgs::msg::dds_::Float64MultiArray_/*")
        tw_sub = _spy(spy, "0/servo_node/delta_twist_cmds/geometry_msgs::msg::dds_::TwistStamped_/*")
        js_sub = _spy(spy, "0/joint_states/sensor_msgs::msg::dds_::JointState_/*")
        wd_sub = _spy(spy, keys.watchdog)
        q_start = robot.plant.joint_state()
        with _running(robot, router.port), _running(driver, router.port):
            sent = _controller_until(spy, keys, 25, lambda step, now: _arm_cmd(step, now, 0.02))
            last_cmd_ns = sent[-1]
            # wait (on messages) for the robot to report itself at rest
            deadline = time.monotonic() + TIMEOUT_S
            states = []
            while not states or np.any(M.read_joint_state(states[-1].payload.to_bytes()).velocity_radps != 0) \
                    or decode_attachment(states[-1].attachment.to_bytes()).source_timestamp_ns < last_cmd_ns:
                assert time.monotonic() < deadline
                states.append(js_sub.recv())
            rest_q = M.read_joint_state(states[-1].payload.to_bytes()).position_rad
            while not np.allclose(driver.plant.joint_state(), rest_q, rtol=0, atol=1e-9):  # the driver reads it
                assert time.monotonic() < deadline
                time.sleep(0.01)  # poll interval of a deadline-bounded wait
            states += _drain(js_sub)
        qd = [(decode_attachment(s.attachment.to_bytes()).source_timestamp_ns,
               M.read_float64_multi_array(s.payload.to_bytes())) for s in _drain(qd_sub)]
        twists = [M.read_twist(s.payload.to_bytes(), M.TWIST_STAMPED) for s in _drain(tw_sub)]
        watchdogs = [decode(s.payload.to_bytes(), str(s.encoding), Watchdog) for s in _drain(wd_sub)]
    # the commands went out both ways, in the controller's frame and through the Jacobian
    moving = [(t, v) for t, v in qd if np.any(v != 0)]
    assert len(moving) >= 20 and all(v.shape == (6,) for _, v in qd)
    assert all(tw.frame_id == "camera" for tw in twists) and any(tw.twist_vw[0] == pytest.approx(0.02)
                                                                   for tw in twists)
    J = robot.plant.robot.jacobian("tool")  # at the final pose; the last moving command maps back to the twist
    np.testing.assert_allclose(J @ moving[-1][1], [0.02, 0, 0, 0, 0, 0.02], atol=2e-3)
    # the robot moved (its own state), the driver's model followed it
    js = [M.read_joint_state(s.payload.to_bytes()) for s in states]
    assert np.linalg.norm(js[-1].position_rad - q_start) > 1e-3
    np.testing.assert_allclose(js[-1].position_rad, rest_q, rtol=0, atol=1e-12)  # at rest: no motion after
    # the watchdog: a zero command and a Watchdog "stopped" within 250 ms of the controller's last command
    first_zero = min(t for t, v in qd if t > last_cmd_ns and not np.any(v))
    assert first_zero - last_cmd_ns <= 250_000_000, (first_zero - last_cmd_ns) / 1e6
    stopped = [w for w in watchdogs if w.state == "stopped" and w.wall_time_ns > last_cmd_ns]
    assert stopped and "no command for" in stopped[0].reason
    assert stopped[0].wall_time_ns - last_cmd_ns <= 250_000_000
    # the robot itself is at rest within 250 ms (its JointState header stamps)
    at_rest = min(j.stamp_ns for j in js if j.stamp_ns > last_cmd_ns and not np.any(j.velocity_radps))
    assert at_rest - last_cmd_ns <= 250_000_000, (at_rest - last_cmd_ns) / 1e6
    assert all(not np.any(j.velocity_radps) for j in js if j.stamp_ns > at_rest)


def test_pioneer_through_ros2_cmd_vel_and_odometry():
    with RouterProcess(timeout_s=TIMEOUT_S) as router, \
            zenoh.open(zenoh_config("client", connect=[router.endpoint])) as spy:
        robot = make_service("ros2-robot", {"scenario": "pioneer-para"})
        driver = make_service("simulator", {"scenario": "pioneer-para", "mode": "realtime", "driver": "ros2",
                                            "teach_frames": 0, "command_timeout_s": 0.15, "wait_for": ["ros2-robot"]})
        cmd_sub = _spy(spy, "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/*")
        odom_sub = _spy(spy, "0/odom/nav_msgs::msg::dds_::Odometry_/*")
        x0 = robot.robot.state[0].copy()
        with _running(robot, router.port), _running(driver, router.port):
            sent = _controller_until(spy, driver.keys, 20, lambda step, now: PioneerCommandMessage(
                timestamp=Timestamp.from_ns(now), step=step, v=0.3, omega=0.05, y_hat=0.5, theta_hat=0.0,
                lateral_error=0.0, stage=2, status="following"))
            deadline = time.monotonic() + TIMEOUT_S
            odo = []
            while not odo or odo[-1].v_mps != 0 or odo[-1].stamp_ns < sent[-1]:
                assert time.monotonic() < deadline
                odo.append(M.read_odometry(odom_sub.recv().payload.to_bytes()))
            rest = world_from_odometry(x0, odo[-1].x_m, odo[-1].y_m, odo[-1].theta_rad)
            while not np.allclose(driver.robot.state[0], rest, rtol=0, atol=1e-9):  # the driver reads it
                assert time.monotonic() < deadline
                time.sleep(0.01)  # poll interval of a deadline-bounded wait
        cmds = [M.read_twist(s.payload.to_bytes()) for s in _drain(cmd_sub)]
    assert any(c.twist_vw[0] == pytest.approx(0.3) and c.twist_vw[5] == pytest.approx(0.05) for c in cmds)
    assert not np.any(cmds[-1].twist_vw)  # the watchdog's zero command
    assert odo[0].x_m == 0.0 and odo[-1].x_m > 0.1  # odometry from where the robot started
    np.testing.assert_allclose(driver.robot.state[0], rest, rtol=0, atol=1e-9)


def test_the_robots_camera_through_ros2_becomes_the_pipelines_frames():
    from catavs.schemas import CameraInfo, FrameInfo, RawImage

    with RouterProcess(timeout_s=TIMEOUT_S) as router, \
            zenoh.open(zenoh_config("client", connect=[router.endpoint])) as spy:
        robot = make_service("ros2-robot", {"scenario": "pioneer-para", "images": True})
        driver = make_service("simulator", {"scenario": "pioneer-para", "mode": "realtime", "driver": "ros2",
                                            "teach_frames": 0, "wait_for": ["ros2-robot"],
                                            "ros2": {"image_topic": "camera/image_raw"}})
        keys = driver.keys
        assert {keys.image, keys.frame, keys.camera_info} <= set(driver.outputs)
        ros_images = _spy(spy, "0/camera/image_raw/sensor_msgs::msg::dds_::Image_/*")
        frames, images, infos = _spy(spy, keys.frame), _spy(spy, keys.image), _spy(spy, keys.camera_info)
        with _running(robot, router.port), _running(driver, router.port):
            got = [decode((s := images.recv()).payload.to_bytes(), str(s.encoding), RawImage)]
            frame = decode((s := frames.recv()).payload.to_bytes(), str(s.encoding), FrameInfo)
            info = decode((s := infos.recv()).payload.to_bytes(), str(s.encoding), CameraInfo)
            ros = M.read_image(ros_images.recv().payload.to_bytes())
    sc_cam = robot._stage  # rendered through the scenario's true camera
    assert sc_cam is not None and ros.encoding == "mono8"
    assert (got[0].width, got[0].height, got[0].encoding) == (ros.pixels.shape[1], ros.pixels.shape[0], "mono8")
    assert (info.width, info.height) == (ros.pixels.shape[1], ros.pixels.shape[0])
    assert frame.phase == "run" and got[0].data and np.frombuffer(got[0].data, np.uint8).max() > 0
