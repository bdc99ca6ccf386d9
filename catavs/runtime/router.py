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

import multiprocessing
import time
from types import TracebackType

import zenoh

from catavs.errors import CatavsError

from .config import free_port, loopback, zenoh_config

__all__ = ["RouterProcess", "run_router", "wait_for_router"]


def run_router(port: int, stop_event, ready_event=None, config_json5: str | None = None) -> None:
    """Run a router listening on ``tcp/127.0.0.1:<port>`` until ``stop_event`` is set.

    ``stop_event`` and ``ready_event`` are ``threading``/``multiprocessing`` events; ``ready_event``
    (optional) is set once the router listens. ``config_json5`` replaces the loopback config (a
    deployment's router: TLS link, users, access control; :mod:`catavs.deploy.zenoh_configs`).
    """
    config = zenoh_config("router", listen=[loopback(port)]) if config_json5 is None else \
        zenoh.Config.from_json5(config_json5)
    with zenoh.open(config):
        if ready_event is not None:
            ready_event.set()
        stop_event.wait()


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
    until the router accepts connections (CatavsError after ``timeout_s``); leaving stops it (stop
    event, then terminate, then kill if it does not exit).
    """

    def __init__(self, port: int | None = None, timeout_s: float = 10.0, config_json5: str | None = None,
                 probe_json5: str | None = None) -> None:
        self.port = free_port() if port is None else int(port)
        self.endpoint = loopback(self.port)
        self._timeout_s = timeout_s
        self._probe = probe_json5
        ctx = multiprocessing.get_context("spawn")
        self._stop = ctx.Event()
        self._ready = ctx.Event()
        self.process = ctx.Process(target=run_router, args=(self.port, self._stop, self._ready, config_json5),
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
        """Stop the router child and wait for it; idempotent."""
        if self.process.pid is None:
            return
        self._stop.set()
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout_s)
