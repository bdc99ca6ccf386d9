"""A Zenoh router inside a Python process (no ``zenohd`` needed).

:func:`run_router` runs one in the calling process until a stop event is set;
:class:`RouterProcess` runs it in a child process started with multiprocessing ``spawn`` (Zenoh
sessions do not survive ``fork``) and returns once the router accepts client connections. The
router listens on ``tcp/127.0.0.1:<port>`` only, with multicast scouting and gossip off
(:func:`catavs.runtime.config.zenoh_config`).

Example::

    with RouterProcess() as router:          # a free port on 127.0.0.1
        connect = [router.endpoint]
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import threading
import time
from types import TracebackType

import zenoh

from catavs.errors import CatavsError

from .config import free_port, loopback, zenoh_config

__all__ = ["RouterProcess", "add_qos_network_rule", "die_with_parent", "run_router", "wait_for_router"]

_PR_SET_PDEATHSIG = 1


def die_with_parent(signum: int = signal.SIGTERM) -> None:
    """Ask Linux to send ``signum`` to the calling process when its parent dies (even by
    SIGKILL): ``prctl(PR_SET_PDEATHSIG)``. A no-op where prctl is missing. Safe in a
    ``preexec_fn`` (the setting survives ``exec``). Note: "parent" is the thread that forked."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _router_child(port: int, ready_event, config_json5: str | None, parent_pid: int,
                  recorder_zids: list[str] | None = None) -> None:
    """The router child's main: it dies with its parent (PR_SET_PDEATHSIG), stops cleanly on
    SIGTERM and ignores SIGINT (a terminal's Ctrl-C reaches the whole foreground group: the
    supervisor stops the services first, the router last)."""
    die_with_parent(signal.SIGTERM)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        return
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGHUP, lambda *_: stop.set())
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    run_router(port, stop, ready_event, config_json5, recorder_zids)


def run_router(port: int, stop_event, ready_event=None, config_json5: str | None = None,
               recorder_zids: list[str] | None = None) -> None:
    """Run a router listening on ``tcp/127.0.0.1:<port>`` until ``stop_event`` is set.

    ``stop_event`` and ``ready_event`` are ``threading``/``multiprocessing`` events; ``ready_event``
    (optional) is set once the router listens. ``config_json5`` replaces the loopback config (a
    deployment's router: TLS link, users, access control; :mod:`catavs.deploy.zenoh_configs`).
    ``recorder_zids``: sessions (recorders) to which puts are dropped, never blocked, when their
    link is full (:func:`catavs.runtime.recorder.recorder_qos_rule`).
    """
    config = zenoh_config("router", listen=[loopback(port)]) if config_json5 is None else \
        zenoh.Config.from_json5(config_json5)
    if recorder_zids:
        from .recorder import recorder_qos_rule

        add_qos_network_rule(config, recorder_qos_rule(recorder_zids))
    with zenoh.open(config):
        if ready_event is not None:
            ready_event.set()
        stop_event.wait()


def add_qos_network_rule(config: zenoh.Config, rule: dict) -> None:
    """Append ``rule`` to ``config``'s ``qos/network`` rules, keeping those it has (a deployment's
    router config brings its own: :func:`catavs.deploy.zenoh_configs.link_qos_rule`)."""
    rules = json.loads(config.get_json("qos/network") or "[]") or []
    config.insert_json5("qos/network", json.dumps([*rules, rule]))


def wait_for_router(port: int, timeout_s: float = 10.0, config_json5: str | None = None) -> None:
    """Return once a client session can connect to ``tcp/127.0.0.1:<port>``; CatavsError after
    ``timeout_s``. Each attempt opens and closes a client session (it fails at once if nothing
    listens); ``config_json5`` is the client's config when it must log in."""
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            config = zenoh_config("client", connect=[loopback(port)]) if config_json5 is None else \
                zenoh.Config.from_json5(config_json5)
            with zenoh.open(config):
                return
        except zenoh.ZError as exc:
            last = exc
            time.sleep(0.02)  # retry interval of a deadline-bounded wait
    raise CatavsError(f"no Zenoh router accepted connections on tcp/127.0.0.1:{port} "
                      f"within {timeout_s} s ({last})")


class RouterProcess:
    """A router in a spawned child process; a context manager.

    ``port`` defaults to a free port; ``endpoint`` is ``tcp/127.0.0.1:<port>``. Entering waits
    until the router accepts connections (CatavsError after ``timeout_s``); leaving stops it
    (SIGTERM, then SIGKILL if it does not exit; never a wait on a dead process). The child dies
    with its parent, even when the parent is SIGKILLed.
    """

    def __init__(self, port: int | None = None, timeout_s: float = 30.0, config_json5: str | None = None,
                 probe_json5: str | None = None, recorder_zids: list[str] | None = None) -> None:
        self.port = free_port() if port is None else int(port)
        self.endpoint = loopback(self.port)
        self._timeout_s = timeout_s
        self._probe = probe_json5
        ctx = multiprocessing.get_context("spawn")
        self._ready = ctx.Event()
        self.process = ctx.Process(target=_router_child, args=(self.port, self._ready, config_json5, os.getpid(),
                                                                    recorder_zids),
                                   name=f"catavs-router-{self.port}", daemon=True)

    def __enter__(self) -> RouterProcess:
        self.process.start()
        try:
            deadline = time.monotonic() + self._timeout_s
            while not self._ready.wait(0.05):
                if not self.process.is_alive() or time.monotonic() > deadline:
                    raise CatavsError(f"router on {self.endpoint} did not start "
                                      f"(exit code {self.process.exitcode})")
            wait_for_router(self.port, max(0.1, deadline - time.monotonic()), self._probe)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    @property
    def pid(self) -> int | None:
        """Process id of the router child (None before it starts)."""
        return self.process.pid

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the router child and wait for it; idempotent. A dead child is only reaped."""
        if self.process.pid is None:
            return
        if self.process.is_alive():
            self.process.terminate()  # SIGTERM: the child closes its session and exits
            self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout_s)
