"""Keys in a terminal during ``catavs play``: space pauses and resumes, s (or the right arrow) sends
one message, q stops. Nothing happens when stdin is not a terminal (a script, a pipe, a test)."""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["play_keys"]


@contextmanager
def play_keys(control, stop_event: threading.Event, say) -> Iterator[bool]:
    """Read keys from the terminal on a thread while inside; yields whether keys are read.
    ``say(text)`` reports each change (paused, resumed, step)."""
    if not sys.stdin.isatty():
        yield False
        return
    import select
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    done = threading.Event()

    def read() -> None:
        while not done.is_set() and not stop_event.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            key = os.read(fd, 8)
            if key == b" ":
                say("paused (space resumes, s steps)" if control.toggle() else "resumed")
            elif key in (b"s", b"\x1b[C"):
                control.step()
                say("step")
            elif key in (b"q", b"\x03"):
                stop_event.set()  # a paused replay sees it within 0.1 s
                say("stopping")

    tty.setcbreak(fd)
    thread = threading.Thread(target=read, name="play-keys", daemon=True)
    thread.start()
    try:
        yield True
    finally:
        done.set()
        thread.join(1.0)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
