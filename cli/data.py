"""``catavs record``, ``replay``, ``reprocess``, ``topics``, ``echo``, ``hz``, ``status``."""

from __future__ import annotations

import threading
import time
from enum import Enum
from pathlib import Path

import typer

from catavs.cli.output import print_json, progress_bar, stdout
from catavs.errors import CatavsError

__all__ = ["echo", "hz", "record", "replay", "reprocess", "status", "topics"]

PORT = typer.Option(7447, "--port", "-p", help="Router port on 127.0.0.1.")
NAMESPACE = typer.Option(None, "--namespace", help="Zenoh namespace.")


def _router(port: int) -> None:
    from catavs.runtime.router import wait_for_router

    wait_for_router(port, timeout_s=3.0)


def record(
    out_dir: Path = typer.Option(Path("runs"), "--out", "-o", help="Directory for the MCAP file."),
    topics: list[str] = typer.Option(None, "--topics", help="Key expressions to keep (default: catavs/**)."),
    port: int = PORT, namespace: str = NAMESPACE,
) -> None:
    """Record every topic (or --topics) to DIR/catavs-<UTC time>.mcap until Ctrl-C.

    Example: catavs record -o runs --topics 'catavs/arm/**'
    """
    import signal

    from catavs.runtime.recorder import run_recorder

    _router(port)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CatavsError(f"--out {out_dir}: cannot create the directory ({err.strerror})") from None
    path = out_dir / time.strftime("catavs-%Y%m%dT%H%M%SZ.mcap", time.gmtime())
    typer.echo(f"recording to {path}; Ctrl-C stops", err=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    result = run_recorder(path, port, stop, namespace=namespace, topics=topics or None)
    gaps = result.get("gaps") or {}
    typer.echo(f"{sum(result['counts'].values())} messages on {len(result['counts'])} topics in {path}; "
               + (f"{sum(gaps.values())} missing ({', '.join(f'{t} {n}' for t, n in gaps.items())})" if gaps
                  else "no gap") + (f"; {result['error']}" if result.get("error") else ""), err=True)
    if result.get("error"):
        raise typer.Exit(1)


def replay(
    file: Path = typer.Argument(..., help="A recording (MCAP)."),
    rate: float = typer.Option(1.0, "--rate", help="Speed factor; 0: as fast as possible."),
    loop: bool = typer.Option(False, "--loop", help="Start over at the end (Ctrl-C stops)."),
    topics: list[str] = typer.Option(None, "--topics", help="Only these topics."),
    start_offset: float = typer.Option(0.0, "--start-offset", help="Skip the first S seconds."),
    port: int = PORT, namespace: str = NAMESPACE,
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object at the end."),
) -> None:
    """Republish a recording with its original timing, with a progress line.

    Example: catavs replay datasets/arm-eye-in-hand.mcap --rate 2 --topics catavs/arm/camera/image
    """
    from catavs.recording import read_run
    from catavs.runtime.replay import replay as run_replay

    read_run(file)  # a missing or damaged file: one line, before the progress bar
    _router(port)
    with progress_bar(f"replay {file.name}", enabled=not as_json) as bar:
        rep = run_replay(file, port, rate=rate, loop=loop, topics=topics or None, start_offset_s=start_offset,
                         namespace=namespace, progress=lambda i, n: bar(i, n, i))
    out = {"file": str(file), "sent": rep.total, "topics": dict(rep.sent), "elapsed_s": rep.elapsed_s,
           "recording_span_s": rep.recording_span_s, "skipped_unknown_schema": rep.skipped_unknown_schema,
           "skipped_bad": dict(rep.skipped_bad),
           "messages_per_s": rep.total / rep.elapsed_s if rep.elapsed_s > 0 else None}
    if as_json:
        print_json(out)
    else:
        stdout.print(f"sent {rep.total} messages in {rep.elapsed_s:.2f} s (recording spans "
                     f"{rep.recording_span_s:.2f} s)" + (f"; skipped {sum(rep.skipped_bad.values())} damaged "
                                                        f"({dict(rep.skipped_bad)})" if rep.skipped_bad else ""))


class Stage(str, Enum):
    tracker = "tracker"
    features = "features"


def reprocess(
    file: Path = typer.Argument(..., help="A recording of a distributed run (with images for --from tracker)."),
    from_stage: Stage = typer.Option(Stage.tracker, "--from", help="Re-run from this stage on."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Re-run the tracker and features (or features only) offline on a recording and compare
    with the features it recorded. Exits 1 when they differ.

    Example: catavs reprocess datasets/arm-eye-in-hand.mcap --from tracker
    """
    from catavs.recording import read_run
    from catavs.runtime.reprocess import reprocess as run

    read_run(file)
    with progress_bar(f"reprocess {file.name}", enabled=not as_json) as bar:
        rep = run(file, from_stage.value, progress=lambda i, n: bar(i, n, i))
    if as_json:
        print_json(rep)
    else:
        stdout.print(f"{rep['frames']} frames re-run from the {rep['from']}: {rep['identical']} identical features, "
                     f"max |Δs| {rep['max_abs_ds']:.3g}, validity differs on {rep['validity_differs']}")
    if rep["identical"] != rep["frames"]:
        raise typer.Exit(1)


def topics(duration: float = typer.Option(2.0, "--duration", help="Listen this long (s)."),
           port: int = PORT, namespace: str = NAMESPACE,
           as_json: bool = typer.Option(False, "--json")) -> None:
    """Topics seen under catavs/** while listening: schema, count, rate, size."""
    from catavs.runtime.introspect import samples, summarise_topics

    _router(port)
    rows = summarise_topics(list(samples(port, "catavs/**", duration, namespace)), duration)
    if as_json:
        print_json(rows)
        return
    for r in rows:
        stdout.print(f"{r['topic']:40s} {r['schema']:28s} {r['count']:6d}  {r['rate_hz']:8.1f} Hz  "
                     f"{r['mean_bytes']:9.0f} B")
    if not rows:
        stdout.print(f"nothing published in {duration:g} s")


def echo(key: str = typer.Argument(..., help="Key expression, e.g. catavs/arm/features/s."),
         count: int = typer.Option(None, "-n", help="Stop after N messages."),
         port: int = PORT, namespace: str = NAMESPACE) -> None:
    """Print each message on KEY as one line of JSON (images: header and byte count) until Ctrl-C."""
    from catavs.runtime.introspect import samples

    _router(port)
    for s in samples(port, key, None, namespace, count):
        typer.echo(f"{s.key} {s.text()}")


def hz(key: str = typer.Argument(..., help="Key expression."),
       duration: float = typer.Option(None, "--duration", help="Stop after this long (s)."),
       port: int = PORT, namespace: str = NAMESPACE) -> None:
    """Rate of KEY, printed every second: messages/s, mean and max gap."""
    from catavs.runtime.introspect import samples

    _router(port)
    times: list[float] = []
    last_print = time.monotonic()
    for s in samples(port, key, duration, namespace):
        times.append(s.t)
        if s.t - last_print >= 1.0 and len(times) > 1:
            gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
            rate = len(gaps) / (times[-1] - times[0])
            typer.echo(f"{key}: {rate:8.1f} Hz  mean gap {1e3 * sum(gaps) / len(gaps):.2f} ms"
                       f"  max gap {1e3 * max(gaps):.2f} ms  ({len(times)} messages)")
            last_print, times = s.t, times[-1:]


def status(port: int = PORT, namespace: str = NAMESPACE, as_json: bool = typer.Option(False, "--json")) -> None:
    """Live services (liveliness tokens) with the counters of their last status."""
    from catavs.runtime.introspect import live_services

    _router(port)
    rows = live_services(port, namespace)
    if as_json:
        print_json(rows)
        return
    for r in rows:
        c = r["counters"]
        stdout.print(f"{r['name']:22s} {r['state']:9s} received {c.get('received', 0):7d}  "
                     f"published {c.get('published', 0):7d}  dropped {c.get('dropped', 0):5d}")
    if not rows:
        stdout.print("no live service")
