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
    from catavs.runtime.bag import bag_info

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
    from catavs.runtime.bag import bag_recover

    out = bag_recover(src, dst, overwrite=overwrite)
    if as_json:
        print_json(out)
    else:
        print_summary(f"recovered {src} -> {dst}", out)
