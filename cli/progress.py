"""Progress and state of a distributed run on stderr: start-up (router, services launched, waiting
for them), teaching, the run (step, error, rate), finishing (services stopping, files written).

Each phase change is one persistent line with the elapsed time (``[  12.3 s] ...``), so a log of
the run shows where the time went; while running, a live bar shows the step, the error and the
rate (only on a terminal)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from catavs.cli.output import stderr

__all__ = ["RunProgress", "run_progress"]


class RunProgress:
    """Callbacks for :func:`catavs.runtime.run.run_launch`: ``event`` (its ``on_event``),
    ``during`` (every controller status: teaching shows here) and ``step`` (its ``progress``)."""

    def __init__(self, bar: Progress | None, n_services: int, budget: int | None, quiet: bool = False) -> None:
        self.bar, self.n, self.budget, self.quiet = bar, n_services, budget, quiet
        self.task = bar.add_task("starting the router", total=None, info="") if bar is not None else None
        self.t0 = time.monotonic()
        self.launched: set[str] = set()
        self.phase = "start"
        self.first_step_at: float | None = None
        self.first_step = 0
        self.last_step = 0
        self.phases: dict[str, float] = {}

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def say(self, text: str) -> None:
        if self.quiet:
            return
        line = f"[{self.elapsed():7.1f} s] {text}"
        (self.bar.console if self.bar is not None else stderr).print(line, highlight=False, markup=False)

    def _describe(self, text: str) -> None:
        if self.bar is not None:
            self.bar.update(self.task, description=text)

    def mark(self, phase: str, text: str) -> None:
        self.phase = phase
        self.phases[phase] = round(self.elapsed(), 1)
        self.say(text)
        self._describe(phase)

    def event(self, name: str, state: str, detail: str) -> None:
        if name == "router" and state == "running":
            self.mark("services", f"router on {detail}; launching {self.n} services")
        elif state == "running" and self.phase in ("start", "services"):
            self.launched.add(name)
            self._describe(f"launching services {len(self.launched)}/{self.n}")
            if len(self.launched) == self.n:
                self.mark("connecting", f"{self.n} services launched ({', '.join(sorted(self.launched))}); "
                          "waiting for them to connect")
        elif state in ("exited", "failed", "restarted", "killed"):
            self.say(f"{name}: {state} {detail}")
        elif state == "stopped" and self.phase not in ("finish",) and name != "router":
            self.mark("finish", "stopping the services (the recorder finishes its file last)")

    def during(self, lx, step: int) -> None:
        if self.phase in ("start", "services", "connecting"):
            self.mark("teach", "services connected; teaching s* (the controller averages the first frames)")

    def step(self, step: int, error: float) -> None:
        now = time.monotonic()
        if self.first_step_at is None:
            self.first_step_at, self.first_step = now, step
            self.mark("run", f"servoing from step {step}")
        self.last_step = step
        rate = (step - self.first_step) / (now - self.first_step_at) if now > self.first_step_at else 0.0
        if self.bar is not None and (step % 5 == 0 or step == self.budget):
            total = self.budget
            self.bar.update(self.task, completed=step + 1, total=total,
                            info=f"step {step + 1}{f'/{total}' if total else ''}  |e| {error:.3g}  "
                                 f"{rate:.1f} steps/s")

    def done(self, text: str) -> None:
        self.mark("done", text)


@contextmanager
def run_progress(label: str, n_services: int, budget: int | None, enabled: bool = True) -> Iterator[RunProgress]:
    """A :class:`RunProgress` with a live bar on stderr when ``enabled`` and stderr is a terminal."""
    if not enabled or not stderr.is_terminal:
        yield RunProgress(None, n_services, budget, quiet=not enabled)
        return
    columns = [TextColumn(f"[bold]{label}[/] {{task.description}}"), BarColumn(), TextColumn("{task.fields[info]}"),
               TimeElapsedColumn()]
    with Progress(*columns, console=stderr, transient=True) as bar:
        yield RunProgress(bar, n_services, budget)
