"""A router slow to start (issue 12, item 9): under load the router took 15.5 s to accept clients
and ``catavs up`` failed on a fixed 10 s timeout. The launch file's ``router.start_timeout_s``
(default 30 s) is now the deadline. The slowness is made, not hoped for: the router's process is
frozen (SIGSTOP) right after it is spawned, for longer than the old 10 s."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from catavs.errors import CatavsError
from catavs.runtime import RouterProcess
from catavs.runtime.launch import Launch, LaunchFile


def _enter_frozen(router: RouterProcess, frozen_s: float) -> BaseException | None:
    """Enter ``router`` (in a thread) while its process is frozen for ``frozen_s``; what entering raised."""
    raised: list[BaseException] = []

    def enter() -> None:
        try:
            router.__enter__()
        except BaseException as exc:  # noqa: BLE001  (handed to the test)
            raised.append(exc)

    thread = threading.Thread(target=enter)
    thread.start()
    deadline = time.monotonic() + 60
    while router.process.pid is None:  # spawned by the thread
        assert time.monotonic() < deadline
        time.sleep(0.001)  # poll interval of a deadline-bounded wait
    os.kill(router.process.pid, signal.SIGSTOP)
    try:
        time.sleep(frozen_s)  # the fault's length
    finally:
        os.kill(router.process.pid, signal.SIGCONT)
    thread.join(300)
    return raised[0] if raised else None


def test_a_router_frozen_longer_than_the_old_10_s_still_starts_within_its_timeout():
    router = RouterProcess(timeout_s=300.0)
    try:
        assert _enter_frozen(router, 12.0) is None
        assert router.process.is_alive()
    finally:
        router.stop()


def test_a_router_slower_than_its_timeout_is_one_clear_error():
    router = RouterProcess(timeout_s=2.0)
    try:
        err = _enter_frozen(router, 4.0)
    finally:
        router.stop()
    assert isinstance(err, CatavsError) and "did not start" in str(err), err


def test_the_launch_gives_the_router_its_start_timeout(monkeypatch):
    seen = {}

    class FakeRouter:
        def __init__(self, port, timeout_s, **kwargs):
            seen["timeout_s"] = timeout_s

        def __enter__(self):
            return self

    monkeypatch.setattr("catavs.runtime.launch.RouterProcess", FakeRouter)
    lf = LaunchFile.model_validate({"name": "t", "router": {"port": 0, "start_timeout_s": 75},
                                    "services": [{"name": "camera", "service": "camera"}]})
    Launch(lf)._start_router()
    assert seen["timeout_s"] == 75
    assert LaunchFile.model_validate({"name": "t", "services": [{"name": "c", "service": "camera"}]}
                                     ).router.start_timeout_s == 30.0
    with pytest.raises(ValueError):
        LaunchFile.model_validate({"name": "t", "router": {"start_timeout_s": 0}, "services": [
            {"name": "c", "service": "camera"}]})
