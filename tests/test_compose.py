"""Process groups (catavs.runtime.compose): toy services in one process hand messages over as
objects, once, in order, counted; bad input is dropped and counted; cycles and bad launch files
are refused with one line; a composed lock-step run equals the separate one and the in-process one.

Every session is a Zenoh client of a router started by the test on a free 127.0.0.1 port, multicast
scouting off. Synchronisation is by queues and events with timeouts, never by sleeps.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager

import numpy as np
import pytest
import zenoh
from zenoh_inbox import Inbox

from catavs.errors import CatavsError
from catavs.runtime import RouterProcess, Service, decode, encode, live_key, status_key, topic, zenoh_config
from catavs.runtime.compose import Group, check_acyclic, run_group
from catavs.runtime.launch import Launch, builtin_launch_text, default_launch, load_launch
from catavs.schemas import FeaturesMessage, PoseInFrame, Timestamp
from catavs.schemas.runtime import ServiceStatus
from catavs.services import REGISTRY

TIMEOUT_S = 15.0
IN = topic("test", "compose", "in")
MID = topic("test", "compose", "mid")
OUT = topic("test", "result", "out")
SPARE = topic("spare", "compose", "x")  # nobody outside listens


def features(step: int) -> FeaturesMessage:
    return FeaturesMessage(timestamp=Timestamp.from_ns(step * 10_000_000), step=step, s=[0.1, 0.2],
                           s_star=[0.0, 0.0], error=[0.1, 0.2], error_norm=0.3, valid=[True])


class Producer(Service):
    """IN -> MID (and SPARE); a step of 99 sends a PoseInFrame on MID (the wrong class)."""

    name = "producer"
    inputs = [(IN, FeaturesMessage)]
    outputs = [MID, SPARE]

    def handle(self, key, message):
        if message.step == 99:
            return [(MID, PoseInFrame.from_matrix(np.eye(4), "x", 1))]
        return [(MID, message.model_copy(update={"error_norm": 2 * message.error_norm})), (SPARE, message)]


class Consumer(Service):
    """MID -> OUT; keeps what it handled (the object itself); a step of 66 raises."""

    name = "consumer"
    inputs = [("catavs/test/compose/*", FeaturesMessage)]  # a key expression, as the tracker's
    outputs = [OUT]
    ignored = [IN]

    def __init__(self) -> None:
        self.handled: list = []

    def handle(self, key, message):
        if message.step == 66:
            raise RuntimeError("boom")
        self.handled.append((key, message))
        return [(OUT, message)]


def status_of(sample) -> ServiceStatus:
    return decode(sample.payload.to_bytes(), str(sample.encoding), ServiceStatus)


@pytest.fixture(scope="module")
def router():
    with RouterProcess() as r:
        yield r


@contextmanager
def group_running(router, ns, services):
    stop, result, error = threading.Event(), {}, []

    def target():
        try:
            result.update(run_group("toy", services, router.port, stop, ns, status_period_s=0.1))
        except Exception as exc:  # noqa: BLE001 - reported to the test
            error.append(exc)
    thread = threading.Thread(target=target, daemon=True)
    with zenoh.open(zenoh_config("client", connect=[router.endpoint], namespace=ns)) as session:
        live = Inbox(session.liveliness().declare_subscriber(f"{live_key('x').rsplit('/', 1)[0]}/*",
                                                             zenoh.handlers.FifoChannel(16), history=True), TIMEOUT_S)
        thread.start()
        try:
            names = {str(live.get().key_expr).rsplit("/", 1)[-1] for _ in services}
            assert names == {s.name for s in services}
            yield session, result, error
        finally:
            stop.set()
            thread.join(TIMEOUT_S)
            assert not thread.is_alive()


def _publish(pub, message) -> None:
    payload, encoding = encode(message)
    pub.put(payload, encoding=encoding)


def test_a_message_is_handed_once_in_order_then_put_and_counted(router):
    producer, consumer = Producer(), Consumer()
    with group_running(router, "t_hand", [producer, consumer]) as (session, result, error):
        seen = Inbox(session.declare_subscriber("catavs/test/**", zenoh.handlers.FifoChannel(256)), TIMEOUT_S)
        status = Inbox(session.declare_subscriber(status_key("consumer"), zenoh.handlers.FifoChannel(256)),
                       TIMEOUT_S)
        pub = session.declare_publisher(IN, congestion_control=zenoh.CongestionControl.BLOCK)
        for step in range(20):
            _publish(pub, features(step))
        got = [seen.get() for _ in range(60)]  # IN (ours, seen by us), MID, OUT per step
        last = status_of(status.wait_for(lambda s: status_of(s).counters.get("handed") == 20))
    assert not error
    # delivered once each, in order, as the very object the producer published (no copy)
    assert [m.step for _, m in consumer.handled] == list(range(20))
    assert {k for k, _ in consumer.handled} == {MID}
    assert [m.error_norm for _, m in consumer.handled] == [pytest.approx(0.6)] * 20
    # still put for outside subscribers; hand-off first: each step's OUT leaves before its MID
    keys = [str(s.key_expr) for s in got]
    assert keys.count(str(MID)) == 20 and keys.count(str(OUT)) == 20
    steps = {k: [decode(s.payload.to_bytes(), str(s.encoding), FeaturesMessage).step for s in got
                 if str(s.key_expr) == k] for k in (str(MID), str(OUT))}
    assert steps[str(MID)] == steps[str(OUT)] == list(range(20))
    for step in range(20):
        at = {k: next(i for i, s in enumerate(got) if str(s.key_expr) == k and
                      decode(s.payload.to_bytes(), str(s.encoding), FeaturesMessage).step == step)
              for k in (str(MID), str(OUT))}
        assert at[str(OUT)] < at[str(MID)], step
    c = last.counters
    assert c["handed"] == 20 and c[f"handed:{MID}"] == 20
    # the consumer's own Zenoh subscription (test/compose/*) took IN from outside, never MID from the group
    assert c[f"ignored:{IN}"] == 20 and c["received"] == 40 and c["dropped"] == 0
    p = result["producer"]
    assert p[f"published:{MID}"] == 20 and p[f"unmatched:{SPARE}"] == 20  # nobody outside takes test/compose/spare
    assert result["consumer"]["handed"] == 20


def test_bad_messages_into_a_group_member_are_dropped_and_counted(router):
    producer, consumer = Producer(), Consumer()
    with group_running(router, "t_bad", [producer, consumer]) as (session, result, error):
        status = Inbox(session.declare_subscriber("catavs/@control/status/*", zenoh.handlers.FifoChannel(256)),
                       TIMEOUT_S)
        pub = session.declare_publisher(IN, congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(b"[", encoding=str(encode(features(0))[1]))       # not JSON: the producer drops it
        _publish(pub, features(99))                                # the producer hands a PoseInFrame
        _publish(pub, features(66))                                # the consumer's handle raises
        outside = session.declare_publisher(MID, congestion_control=zenoh.CongestionControl.BLOCK)
        _publish(outside, features(5))                             # from outside the group: through Zenoh
        status.wait_for(lambda s: status_of(s).name == "consumer" and status_of(s).counters.get("handed") == 1
                        and len(consumer.handled) == 1)  # (two paths: wait for this one before the next)
        _publish(pub, features(1))                                 # still running
        done = status.wait_for(lambda s: status_of(s).name == "consumer" and status_of(s).counters.get(
            "handed") == 2 and len(consumer.handled) == 2)
        prod = status_of(status.wait_for(lambda s: status_of(s).name == "producer"
                                         and status_of(s).counters.get("dropped") == 1))
    assert not error
    c = status_of(done).counters
    assert c["dropped.wrong_schema"] == 1 and c["dropped.handler_error"] == 1 and c["dropped"] == 2
    assert [m.step for _, m in consumer.handled] == [5, 1]  # the outside one through Zenoh, then the handed one
    assert prod.counters["dropped.bad_json"] == 1


def test_a_group_whose_services_form_a_cycle_is_refused():
    class Back(Service):
        name = "back"
        inputs = [(OUT, FeaturesMessage)]
        outputs = [IN]

    with pytest.raises(CatavsError, match=r"cycle \(producer -> consumer -> back -> producer\)"):
        check_acyclic([Producer(), Consumer(), Back()], "loop")

    class Itself(Service):
        name = "itself"
        inputs = [(MID, FeaturesMessage)]
        outputs = [MID]

    with pytest.raises(CatavsError, match=r"cycle \(itself -> itself\)"):
        check_acyclic([Itself()])
    check_acyclic([Producer(), Consumer()])  # one way: fine


def test_an_undeclared_output_handed_back_is_dropped_not_recursed():
    class Sneaky(Consumer):  # declares OUT only, but answers on IN too: a cycle check cannot see it
        name = "sneaky"
        inputs = [(MID, FeaturesMessage)]

        def handle(self, key, message):
            return [(IN, message)]

    class FakeSession:
        def declare_publisher(self, key, **_):
            class Pub:
                matching_status = type("M", (), {"matching": False})()
            return Pub()

    producer, sneaky = Producer(), Sneaky()
    group = Group("g", [producer, sneaky], FakeSession())
    p, s = group.runners

    def as_the_receive_loop():  # which publishes under the producer's own lock
        with p.lock:
            p.publish(producer.handle(IN, features(3)))  # producer -> sneaky -> (IN, undeclared): only put

    worker = threading.Thread(target=as_the_receive_loop, daemon=True)
    worker.start()
    worker.join(20.0)
    assert not worker.is_alive(), "the hand-off deadlocked on the producer's own lock"
    assert s.counters["handed"] == 1 and s.counters["undeclared:" + IN] == 1
    assert p.counters["received"] == 0 and p.counters["dropped"] == 0


def test_a_member_on_the_chain_is_refused_without_waiting_for_its_lock():
    """The last guard: a hand-off that re-enters a member on the chain (its lock held by this
    thread) is dropped and counted, never waited for."""
    from catavs.runtime.compose import _take

    class FakeSession:
        def declare_publisher(self, key, **_):
            return None

    group = Group("g", [Producer(), Consumer()], FakeSession())
    p, _ = group.runners
    done = threading.Event()

    def reenter():
        with p.lock:
            _take(p, IN, features(1), (FeaturesMessage,), [p])
        done.set()

    threading.Thread(target=reenter, daemon=True).start()
    assert done.wait(20.0), "re-entering a member on the chain deadlocked"
    assert p.counters["dropped.handoff_cycle"] == 1 and p.counters["received"] == 1


def test_newest_wins_moves_to_the_groups_external_input():
    class Newest(Consumer):
        newest_only = [MID]

    producer = Producer()
    Group("g", [producer, Newest()], type("S", (), {"declare_publisher": lambda self, k, **_: None})())
    assert list(producer.newest_only) == [IN]


def test_the_cameras_teach_and_phase_first_views_are_never_superseded():
    """Where newest-wins moved up to the camera's View (a group), the camera keeps every teach
    View and a phase's first View (the tracker's initialisation); a run's later Views give way."""
    from catavs.schemas import View
    from catavs.schemas.sim import pose_from_matrix
    from catavs.services.camera import CameraService

    class Sample:
        def __init__(self, body: bytes) -> None:
            self.payload = type("P", (), {"to_bytes": lambda _self: body})()

    def view(step, phase):
        return Sample(encode(View(timestamp=Timestamp.from_ns(step), step=step, phase=phase,
                                  T_camera_scene=pose_from_matrix(np.eye(4))))[0])

    keep = CameraService.supersedable
    assert not keep(None, "v", view(0, "teach")) and not keep(None, "v", view(3, "teach"))
    assert not keep(None, "v", view(0, "run"))
    assert keep(None, "v", view(4, "run"))
    assert keep(None, "v", Sample(b"\x00\x01 not json"))  # not a View: decoding drops it, counted


def _launch(services, **extra):
    return {"name": "x", "params": {"scenario": "arm-eye-in-hand"}, "services": services, **extra}


@pytest.mark.parametrize("services, message", [
    ([{"name": "r", "service": "recorder", "process": "g"}], "a recorder cannot join a process group"),
    ([{"name": "r", "service": "ros2-robot", "process": "g"}], "a ros2-robot cannot join a process group"),
    ([{"name": "c", "service": "camera", "process": "a b"}], "not a plain key"),
    ([{"name": "c", "service": "camera", "process": "a/b"}], "not a plain name"),
    ([{"name": "c", "service": "controller-arm", "process": "g"}, {"name": "s", "service": "simulator",
                                                                    "process": "g"}],
     "data would flow in a cycle (controller-arm -> simulator -> controller-arm)"),
    ([{"name": "c", "service": "camera", "process": "tracker"}, {"name": "tracker", "service": "tracker"}],
     "has the name of a service outside it"),
    ([{"name": "c", "service": "camera", "process": "Vision"}, {"name": "t", "service": "tracker",
                                                                  "process": "vision"}],
     "differ only in case"),
    ([{"name": "c", "service": "camera", "process": "g", "restart": {"policy": "no"}},
      {"name": "t", "service": "tracker", "process": "g"}], "different restart policies"),
])
def test_bad_process_groups_are_one_line_errors(tmp_path, services, message):
    import yaml

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_launch(services)))
    with pytest.raises(CatavsError) as info:
        load_launch(path, REGISTRY)
    assert message in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_a_group_is_one_child_stopped_at_its_earliest_members_rank():
    launch = default_launch("arm-eye-in-hand", record="r.mcap", compose=True)
    lx = Launch(launch)
    names = [p.name for p in lx.procs]
    assert names == ["pipeline", "simulator", "recorder"]
    group = lx.procs[0]
    assert group.names == ["camera", "tracker", "features", "controller-arm"]
    assert group.rank == 1  # the controller's: it stops right after the simulator
    cmd = lx.command(group)
    assert cmd[3:4] == ["service-group"] and cmd.count("--member") == 4
    assert set(lx.states()) == {"camera", "tracker", "features", "controller-arm", "simulator", "recorder"}
    sim = next(e for e in launch.services if e.service == "simulator")
    assert set(launch.params_of(sim)["wait_for"]) == {"camera", "tracker", "features", "controller-arm", "recorder"}
    assert "process" not in builtin_launch_text("arm-eye-in-hand")  # the shipped files stay as they were


def test_service_group_cli_refuses_bad_members_in_one_line():
    import subprocess
    import sys

    for member, message in (("{", "not JSON"), ('{"service": "recorder"}', "cannot join a process group"),
                            ('{"service": "camera", "params": {"fps": -1}}', "parameter fps"),
                            ('{"service": 5}', '"service": "..."'), ('{"service": "tracker", "name": 7}', "give"),
                            ('{"service": "tracker", "name": "a/b"}', "not a plain name")):
        proc = subprocess.run([sys.executable, "-m", "catavs.cli", "service-group", "--group", "g",
                               "--member", member], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr


@pytest.mark.slow
def test_composed_lockstep_run_equals_separate_and_in_process(tmp_path):
    from catavs.recording.runs import result_from_recording
    from catavs.runner import simulate
    from catavs.runtime.run import run_launch
    from catavs.scenario import load_scenario

    steps = 12
    results = {}
    for layout in ("separate", "composed"):
        rec = tmp_path / f"{layout}.mcap"
        launch = default_launch("arm-eye-in-hand", record=str(rec), max_steps=steps, compose=layout == "composed")
        launch = launch.model_copy(update={"namespace": f"test-compose-{layout}"})
        run = run_launch(launch, "arm", log_dir=tmp_path / f"logs-{layout}", timeout_s=600)
        assert run.end is not None
        results[layout] = (run, result_from_recording(rec))
    ref = simulate(load_scenario("arm-eye-in-hand"), "image", max_steps=steps)
    sep, comp = results["separate"][1], results["composed"][1]
    assert comp.s.shape == sep.s.shape == ref.s.shape
    for other in (sep, ref):
        np.testing.assert_allclose(comp.s, other.s, rtol=0, atol=1e-9)
        np.testing.assert_allclose(comp.twist_applied, other.twist_applied, rtol=0, atol=1e-9)
    # the group handed every image, sites and estimate; the recorder still got them all
    run = results["composed"][0]
    tracker, features_, controller = (run.statuses[n].counters for n in ("tracker", "features", "controller-arm"))
    assert tracker["handed:catavs/arm/camera/image"] == run.statuses["camera"].counters[
        "published:catavs/arm/camera/image"]
    assert features_["handed:catavs/arm/tracker/sites"] > steps
    assert controller["handed:catavs/arm/features/s"] > steps
    published, recorded = run.published(), run.recorded()
    data = {t: n for t, n in published.items() if t.startswith("catavs/") and "/@" not in t}
    assert data and all(recorded.get(t) == n for t, n in data.items()), (data, recorded)


def test_up_compose_groups_the_pipeline_of_a_launch_file():
    from catavs.runtime.launch import LAUNCH_DIR, composed

    launch = composed(load_launch(LAUNCH_DIR / "arm-eye-in-hand.yaml", REGISTRY))
    assert {g: [e.name for e in m] for g, m in launch.groups().items()} == {
        "pipeline": ["camera", "tracker", "features", "controller-arm"]}
    assert [p.name for p in Launch(launch).procs] == ["pipeline", "simulator", "recorder"]


def test_a_killed_group_is_restarted_as_one_child_and_every_member_comes_back():
    import subprocess
    import time

    from catavs.runtime.config import free_port, loopback
    from catavs.runtime.launch import LaunchFile
    from catavs.runtime.service import wait_alive

    launch = LaunchFile.model_validate({
        "name": "t", "router": {"port": free_port()}, "params": {"scenario": "arm-eye-in-hand"},
        "restart": {"policy": "on-failure", "max_restarts": 2, "backoff_s": 0.1},
        "services": [{"name": "features", "service": "features", "process": "g"},
                     {"name": "controller-arm", "service": "controller-arm", "process": "g"}]})
    events: list = []
    deadline_s = 300.0  # deadlines only (a loaded machine), never timings

    def alive(port):
        with zenoh.open(zenoh_config("client", connect=[loopback(port)])) as s:
            wait_alive(s, ["features", "controller-arm"], threading.Event(), deadline_s)

    with Launch(launch, lambda *e: events.append(e)) as lx:
        alive(lx.port)
        pid = lx.pid("features")
        assert pid == lx.pid("controller-arm") == lx.pid("g")  # one process
        subprocess.run(["kill", "-9", str(pid)], check=True)
        deadline = time.monotonic() + deadline_s
        while not any(e[0] == "g" and e[1] == "restarted" for e in events):
            assert time.monotonic() < deadline, events
            lx.poll()
            time.sleep(0.05)  # supervision period
        assert lx.pid("controller-arm") not in (None, pid)
        assert lx.states() == {"features": "running", "controller-arm": "running"}
        alive(lx.port)
    assert ("g", "exited", "code -9; restarting in 0.10 s") in events
    assert ("g", "stopped", "code 0") in events  # SIGTERM: a clean stop of the whole group


def test_bench_loop_layout_options_are_checked_before_anything_starts():
    from catavs.bench.loop import _layout, bench_loop

    with pytest.raises(CatavsError, match="--observe 'everything': use all or commands"):
        bench_loop(observe="everything")
    with pytest.raises(CatavsError, match="trackr not among"):
        default_launch("arm-eye-in-hand", compose=("trackr",))
    assert [_layout(c) for c in (False, True, ("tracker", "features"))] == [
        "separate", "composed", "composed:tracker+features"]
