"""Replay a recording onto Zenoh: every message republished on its topic, in its wire form
(:mod:`catavs.runtime.wire`: images back to binary), with the recording's timing.

Timing: message ``i`` is sent ``(log_time_i - log_time_first) / rate`` after the start, where
"first" is the first message at or after ``start_offset_s``; ``rate = 0`` sends as fast as the
router takes them (BLOCK congestion control: nothing dropped). ``loop`` starts over at the end.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from catavs.errors import CatavsError, RecordingError
from catavs.recording import recorded_messages

from .config import loopback, zenoh_config
from .wire import encode

__all__ = ["ReplayControl", "ReplayReport", "replay"]

log = logging.getLogger(__name__)


@dataclass
class ReplayReport:
    sent: Counter = field(default_factory=Counter)  # per topic
    skipped_unknown_schema: int = 0
    skipped_bad: Counter = field(default_factory=Counter)  # damaged messages, by reason (not_json, invalid, ...)
    elapsed_s: float = 0.0  # publishing (after loading)
    load_s: float = 0.0  # reading and validating the recording
    recording_span_s: float = 0.0

    @property
    def total(self) -> int:
        return sum(self.sent.values())


class ReplayControl:
    """Pause, resume and single-step a running :func:`replay` from another thread (the CLI's
    keyboard: space, s). After a pause or a step the next message goes out at once and the ones
    after it keep their recorded gaps."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.paused = False
        self._steps = 0

    def toggle(self) -> bool:
        """Pause if running, resume if paused; returns whether it is now paused."""
        with self._cond:
            self.paused = not self.paused
            self._cond.notify_all()
            return self.paused

    def step(self) -> None:
        """Pause (if running) and let exactly one more message go."""
        with self._cond:
            self.paused = True
            self._steps += 1
            self._cond.notify_all()

    def gate(self, stop_event=None) -> bool:
        """Block while paused with no step to take (or until ``stop_event``); True if it blocked
        or took a step (the caller then resyncs its clock)."""
        with self._cond:
            if not self.paused:
                return False
            while self.paused and self._steps == 0 and not (stop_event is not None and stop_event.is_set()):
                self._cond.wait(0.1)  # wake up to look at stop_event
            if self.paused and self._steps:
                self._steps -= 1
            return True


def replay(path: str | Path, port: int, *, rate: float = 1.0, loop: bool = False,
           topics: Iterable[str] | None = None, start_offset_s: float = 0.0, namespace: str | None = None,
           progress: Callable[[int, int], None] | None = None, stop_event=None,
           control: ReplayControl | None = None) -> ReplayReport:
    """Republish ``path`` on the router at ``tcp/127.0.0.1:<port>``; ``progress(sent, total)``;
    ``control`` pauses, resumes and steps it."""
    if rate < 0:
        raise CatavsError(f"--rate {rate:g}: must be >= 0 (0: as fast as possible)")
    if start_offset_s < 0:
        raise CatavsError(f"--start-offset {start_offset_s:g}: must be >= 0")
    t_load = time.monotonic()
    bad: Counter = Counter()
    items = list(recorded_messages(path, topics, bad))
    if not items:
        raise RecordingError(f"{path}: no message to replay" + (" on those topics" if topics else ""))
    t_first = min(t for _, t, _ in items)
    items = [it for it in items if it[1] - t_first >= start_offset_s * 1e9]
    items.sort(key=lambda it: it[1])  # log-time order (stable: write order among equal times)
    report = ReplayReport(load_s=time.monotonic() - t_load, skipped_bad=bad)
    if not items:
        return report
    t0 = items[0][1]
    report.recording_span_s = (items[-1][1] - t0) / 1e9
    config = zenoh_config("client", connect=[loopback(port)], namespace=namespace)
    with zenoh.open(config) as session:
        pubs: dict[str, zenoh.Publisher] = {}
        start = time.monotonic()
        while True:
            lap = time.monotonic()
            for i, (topic, t_ns, message) in enumerate(items):
                if stop_event is not None and stop_event.is_set():
                    loop = False
                    break
                if message is None:
                    report.skipped_unknown_schema += 1
                    continue
                if control is not None and control.gate(stop_event):
                    if stop_event is not None and stop_event.is_set():
                        loop = False
                        break
                    lap = time.monotonic() - (t_ns - t0) / 1e9 / rate if rate > 0 else lap  # this one now
                if rate > 0:
                    delay = lap + (t_ns - t0) / 1e9 / rate - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)  # the recording's timing
                pub = pubs.get(topic)
                if pub is None:
                    pub = pubs[topic] = session.declare_publisher(
                        topic, congestion_control=zenoh.CongestionControl.BLOCK)
                payload, encoding = encode(message)
                pub.put(payload, encoding=encoding)
                report.sent[topic] += 1
                if progress is not None:
                    progress(i + 1, len(items))
            if not loop:
                break
        report.elapsed_s = time.monotonic() - start
    return report
