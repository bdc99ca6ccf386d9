"""Shared console output for the CLI: progress bars on stderr, summary tables on stdout."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

stdout = Console()
stderr = Console(stderr=True)


def wide() -> Console:
    """The console for tables: stdout on a terminal, else 120 columns (a pipe or a file: names unfolded)."""
    return stdout if stdout.is_terminal else Console(width=120)


@contextmanager
def progress_bar(label: str, enabled: bool = True) -> Iterator:
    """A progress callback ``(done, total, value)`` drawing a bar on stderr (no-op if disabled)."""
    if not enabled:
        yield lambda done, total, value: None
        return
    columns = [TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TextColumn("{task.fields[value]}"), TimeElapsedColumn()]
    with Progress(*columns, console=stderr, transient=True) as bar:
        task = bar.add_task(label, total=None, value="")

        def update(done: int, total: int, value: float) -> None:
            if done % 10 == 0 or done == total:
                bar.update(task, completed=done, total=total, value=f"{value:.3g}")

        yield update


def _fmt(v) -> str:
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={x}" for k, x in v.items())
    return "—" if v is None else str(v)


def print_summary(title: str, summary: dict) -> None:
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("field", style="bold")
    table.add_column("value")
    for k, v in summary.items():
        table.add_row(k, _fmt(v))
    stdout.print(table)


def print_json(obj) -> None:
    """One JSON object on stdout (NaN and infinities become null: JSON has neither)."""

    def clean(o):
        if isinstance(o, float) and not math.isfinite(o):
            return None
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        return o

    print(json.dumps(clean(obj)))
