"""Two hosts on one machine (tests, ``catavs bench faults``): network namespaces joined by a veth pair.

``NetnsPair`` creates ``<prefix>-robot`` (10.77.0.1/24) and ``<prefix>-base`` (10.77.0.2/24),
each with its loopback up, and removes them on close (the veth goes with them). ``cut()`` /
``restore()`` set the robot's end of the link down / up (``ip link set ... down``), which is what
a cable pulled out looks like to both sides. ``skip_reason()`` says why namespaces cannot be
made here (not root, no ``ip``), for ``pytest.skip``. ``Deployment`` runs ``catavs deploy`` for
both hosts inside them and finds a service's process. Needs root and iproute2.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from catavs.errors import CatavsError

ADDRESSES = {"robot": "10.77.0.1", "base": "10.77.0.2"}


def _ip(*args: str, ns: str | None = None) -> subprocess.CompletedProcess:
    cmd = (["ip", "netns", "exec", ns] if ns else []) + ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


def skip_reason() -> str | None:
    """Why the tests cannot create namespaces here (None: they can)."""
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    probe = f"cvprobe{os.getpid()}"
    made = _ip("netns", "add", probe)
    if made.returncode != 0:
        return f"cannot create a network namespace: {made.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


class NetnsPair:
    def __init__(self, prefix: str | None = None) -> None:
        prefix = prefix or f"cv{os.getpid() % 100000}"
        self.ns = {"robot": f"{prefix}-robot", "base": f"{prefix}-base"}
        self.veth = {"robot": f"{prefix}r", "base": f"{prefix}b"}
        for host in ("robot", "base"):
            _ip("netns", "del", self.ns[host])  # left over by a killed run
        try:
            for host in ("robot", "base"):
                self._check(_ip("netns", "add", self.ns[host]))
            self._check(_ip("link", "add", self.veth["robot"], "type", "veth", "peer", "name", self.veth["base"]))
            for host in ("robot", "base"):
                self._check(_ip("link", "set", self.veth[host], "netns", self.ns[host]))
                self._check(_ip("addr", "add", f"{ADDRESSES[host]}/24", "dev", self.veth[host], ns=self.ns[host]))
                self._check(_ip("link", "set", "lo", "up", ns=self.ns[host]))
                self._check(_ip("link", "set", self.veth[host], "up", ns=self.ns[host]))
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _check(result: subprocess.CompletedProcess) -> None:
        if result.returncode != 0:
            raise CatavsError(f"{' '.join(result.args)}: {result.stderr.strip()}")

    def exec(self, host: str, cmd: list[str]) -> list[str]:
        """``cmd`` run inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.ns[host], *cmd]

    def cut(self) -> None:
        self._check(_ip("link", "set", self.veth["robot"], "down", ns=self.ns["robot"]))

    def restore(self) -> None:
        self._check(_ip("link", "set", self.veth["robot"], "up", ns=self.ns["robot"]))

    def close(self) -> None:
        for host in ("robot", "base"):
            _ip("netns", "del", self.ns[host])


CATAVS = [sys.executable, "-m", "catavs.cli"]


class Deployment:
    """``catavs deploy MANIFEST --host H --until-end`` for both hosts, each in its namespace."""

    def __init__(self, pair: NetnsPair, manifest: Path, work: Path, extra_args: list[str] | None = None) -> None:
        self.pair, self.manifest, self.work = pair, manifest, work
        self.extra_args = list(extra_args or [])
        self.run_dir = {h: work / h for h in ("robot", "base")}
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self) -> Deployment:
        for host in ("robot", "base"):
            out = open(self.work / f"{host}.out", "wb")  # noqa: SIM115 (the child keeps it)
            cmd = [*CATAVS, "deploy", str(self.manifest), "--host", host, "--run-dir", str(self.run_dir[host]),
                   "--until-end", *self.extra_args]
            self.procs[host] = subprocess.Popen(self.pair.exec(host, cmd), stdout=out, stderr=subprocess.STDOUT)
            out.close()
        return self

    def wait(self, timeout_s: float = 300.0) -> dict[str, int]:
        deadline = time.monotonic() + timeout_s
        codes = {}
        for host, proc in self.procs.items():
            try:
                codes[host] = proc.wait(max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[host] = proc.wait()
        return codes

    def output(self, host: str) -> str:
        return (self.work / f"{host}.out").read_text(errors="replace")

    def stop(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(2)
        for proc in self.procs.values():
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def robot_state(self) -> dict | None:
        path = self.run_dir["robot"] / "robot-state.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None

    def wait_step(self, step: int, timeout_s: float = 120.0, watchdog: str | None = None) -> dict:
        """Poll the driver's state file until the run reached ``step`` (and, if given, the
        watchdog is in state ``watchdog``); deadline-bounded."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.robot_state()
            if st is not None and st["step"] >= step and watchdog in (None, st.get("watchdog")):
                return st
            if any(p.poll() is not None for p in self.procs.values()):
                raise CatavsError(f"a host stopped early: robot: {self.output('robot')[-800:]} "
                                  f"base: {self.output('base')[-800:]}")
            time.sleep(0.05)  # poll interval of a deadline-bounded wait
        raise CatavsError(f"the run did not reach step {step} (watchdog {watchdog}) in {timeout_s} s; "
                          f"state: {self.robot_state()}")

    def pid(self, host: str, name: str) -> int | None:
        """The pid of service ``name`` of ``host`` (the process whose command line names its client
        config; a process group's: give the group's name)."""
        marker = str(self.run_dir[host].resolve() / "zenoh" / f"{name}.json5")
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                argv = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if marker.encode() in argv and (b"service" in argv or b"service-group" in argv):
                return int(entry.name)
        return None
