"""``catavs bag``: MCAP recordings — summary and crash recovery."""

from __future__ import annotations

from pathlib import Path

import typer

from catavs.cli.output import print_json, print_summary

app = typer.Typer(help="MCAP recordings: info, recover.", no_args_is_help=True)


def _utc(ns) -> str:
    import datetime as dt

    if not isinstance(ns, int):
        return "—"
    t = dt.datetime.fromtimestamp(ns / 1e9, dt.timezone.utc)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.1f} kB"


@app.command("info")
def info(path: Path = typer.Argument(..., help="An .mcap file."),
         as_json: bool = typer.Option(False, "--json", help="One JSON object (times in ns since the epoch).")) -> None:
    """Topics, schemas, message counts, rates and duration of a recording: one table.

    Example: catavs bag info datasets/pioneer-para.mcap
    """
    from rich.table import Table

    from catavs.cli.output import wide
    from catavs.recording import bag_info

    out = bag_info(path)
    if as_json:
        print_json(out)
        return
    topics = out.get("topics", {})
    size = path.stat().st_size if path.is_file() else 0
    duration = out.get("duration_s")
    head = (f"{path}: {_size(size)}, {out.get('messages', 0)} messages, "
            f"{f'{duration:.2f} s' if isinstance(duration, int | float) else '—'}, "
            f"{_utc(out.get('start_ns'))} to {_utc(out.get('end_ns'))}"
            f"{'' if out.get('finished', True) else ' (unfinished: catavs bag recover)'}")
    console = wide()
    console.print(head, highlight=False, markup=False)
    table = Table()
    for col, justify in (("topic", "left"), ("schema", "left"), ("messages", "right"), ("rate", "right")):
        table.add_column(col, justify=justify, no_wrap=col == "topic", overflow="fold")
    for name, t in (topics.items() if isinstance(topics, dict) else ()):
        t = t if isinstance(t, dict) else {}
        rate = t.get("rate_hz")
        table.add_row(name, ", ".join(t.get("schemas", [])), str(t.get("count", "")),
                      f"{rate:.1f} Hz" if isinstance(rate, int | float) else "—")
    console.print(table)
    rest = {k: v for k, v in out.items() if k not in ("topics", "path", "finished", "messages", "start_ns",
                                                       "end_ns", "duration_s")}
    if rest:
        print_summary("", rest)


@app.command("recover")
def recover(src: Path = typer.Argument(..., help="A recording left unfinished (e.g. by a crash)."),
            dst: Path = typer.Argument(..., help="Where to write the recovered, valid file."),
            overwrite: bool = typer.Option(False, "--overwrite"),
            as_json: bool = typer.Option(False, "--json")) -> None:
    """Rewrite an unfinished recording up to its last complete chunk into a valid file.

    Example: catavs bag recover crashed.mcap recovered.mcap
    """
    from catavs.recording import bag_recover

    out = bag_recover(src, dst, overwrite=overwrite)
    if as_json:
        print_json(out)
    else:
        print_summary(f"recovered {src} -> {dst}", out)


@app.command("export")
def export(src: Path = typer.Argument(..., help="A catavs recording (MCAP)."),
           dst: Path = typer.Argument(..., help="The file to write."),
           fmt: str = typer.Option("ros2", "--format", help="ros2: a ROS 2 bag (MCAP, CDR, ros2msg schemas)."),
           as_json: bool = typer.Option(False, "--json", help="Print one JSON object.")) -> None:
    """Export a recording for other tools; ``ros2``: ``ros2 bag info/play DST`` take it.

    Example: catavs bag export datasets/pioneer-para.mcap para-ros2.mcap --format ros2
    """
    import time

    from catavs.errors import CatavsError
    from catavs.export.ros2bag import export_ros2

    if fmt != "ros2":
        raise CatavsError(f"--format {fmt}: unknown; the one format is ros2")
    t0 = time.perf_counter()
    report = export_ros2(src, dst)
    elapsed = time.perf_counter() - t0
    out = {"file": str(dst), "export_s": round(elapsed, 3), "topics": {t: {"type": report.types[t], "count": n}
                                                                       for t, n in report.counts.items()},
           "skipped": dict(report.skipped)}
    if as_json:
        import json

        typer.echo(json.dumps(out))
    else:
        typer.echo(f"wrote {sum(report.counts.values())} messages on {len(report.counts)} topics to {dst} "
                   f"in {elapsed:.2f} s; not exported: {sum(report.skipped.values())} messages on "
                   f"{len(report.skipped)} topics ({', '.join(sorted(report.skipped))})")
