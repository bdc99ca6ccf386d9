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

PORT = typer.Option(None, "--port", "-p", help="Router port on 127.0.0.1 (default: the running `catavs up` "
                    "or `demo`, from the run registry; else 7447).")
NAMESPACE = typer.Option(None, "--namespace", help="Zenoh namespace (default: the registered run's).")


def _router(port: int | None, namespace: str | None = None) -> tuple[int, str | None]:
    """The router's port and namespace (``--port``, else the run registry, else 7447), once it accepts."""
    from catavs.cli.ports import resolve
    from catavs.runtime.router import wait_for_router

    port, namespace = resolve(port, namespace)
    wait_for_router(port, timeout_s=3.0)
    return port, namespace


def record(
    keys: list[str] = typer.Argument(None, help="Key expressions to keep (as --topics)."),
    out_dir: Path = typer.Option(Path("runs"), "--out", "-o", help="Directory for the MCAP file."),
    topics: list[str] = typer.Option(None, "--topics", help="Key expressions to keep (default: catavs/**)."),
    all_topics: bool = typer.Option(False, "--all", "-a", help="Every topic under catavs/** (the default; "
                                    "ROS 2's record -a)."),
    duration: float = typer.Option(None, "--duration", "-d", min=0.0, help="Stop after this many seconds."),
    max_bag_size: float = typer.Option(None, "--max-bag-size", "-b", min=0.001, help="Split into files of "
                                       "about this many MB: DIR/catavs-<time>-000.mcap, -001, ..."),
    port: int = PORT, namespace: str = NAMESPACE,
) -> None:
    """Record every topic (or the given key expressions) to DIR/catavs-<UTC time>.mcap until Ctrl-C
    or --duration.

    Example: catavs record -a -o runs --duration 10 --max-bag-size 100
    """
    import signal

    from catavs.runtime.recorder import run_recorder

    selected = [*(keys or []), *(topics or [])]
    if all_topics and selected:
        raise CatavsError("record: give --all or key expressions, not both")
    topics = selected
    port, namespace = _router(port, namespace)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CatavsError(f"--out {out_dir}: cannot create the directory ({err.strerror})") from None
    path = out_dir / time.strftime("catavs-%Y%m%dT%H%M%SZ.mcap", time.gmtime())
    until = f"for {duration:g} s" if duration is not None else "until Ctrl-C"
    typer.echo(f"recording tcp/127.0.0.1:{port} to {path} {until}", err=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    timer = threading.Timer(duration, stop.set) if duration is not None else None
    if timer is not None:
        timer.daemon = True
        timer.start()
    split = int(max_bag_size * 1e6) if max_bag_size is not None else None
    result = run_recorder(path, port, stop, namespace=namespace, topics=topics or None, split_bytes=split)
    if timer is not None:
        timer.cancel()
    files = result.get("files") or [str(path)]
    gaps = result.get("gaps") or {}
    typer.echo(f"{sum(result['counts'].values())} messages on {len(result['counts'])} topics; "
               f"wrote {', '.join(files)}; "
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
    view: bool = typer.Option(False, "--view", help="Serve a Foxglove live view on ws://127.0.0.1:8765 meanwhile."),
) -> None:
    """Republish a recording with its original timing, with a progress line. In a terminal:
    space pauses and resumes, s (or the right arrow) sends one message, q stops.

    Example: catavs play datasets/arm-eye-in-hand.mcap --rate 2 --topics catavs/arm/camera/image
    """
    from catavs.cli.keys import play_keys
    from catavs.cli.output import stderr
    from catavs.recording import read_run
    from catavs.runtime.replay import ReplayControl
    from catavs.runtime.replay import replay as run_replay

    if next(read_run(file), None) is None:  # a missing, damaged or empty file: one line, before connecting
        raise CatavsError(f"{file}: no complete message to play (cut before its first chunk was written?)")
    port, namespace = _router(port, namespace)
    from catavs.cli.view import live_view

    control, stop = ReplayControl(), threading.Event()
    with play_keys(control, stop, lambda text: stderr.print(f"play: {text}", highlight=False)) as keys:
        if keys and not as_json:
            stderr.print("play: space pauses and resumes, s steps one message, q stops", highlight=False)
        with live_view(view, port, namespace=namespace), \
                progress_bar(f"play {file.name}", enabled=not as_json) as bar:
            rep = run_replay(file, port, rate=rate, loop=loop, topics=topics or None, start_offset_s=start_offset,
                             namespace=namespace, progress=lambda i, n: bar(i, n, i), stop_event=stop,
                             control=control)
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
    from catavs.services import REGISTRY

    read_run(file)
    with progress_bar(f"reprocess {file.name}", enabled=not as_json) as bar:
        rep = run(file, REGISTRY, from_stage.value, progress=lambda i, n: bar(i, n, i))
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

    port, namespace = _router(port, namespace)
    rows = summarise_topics(list(samples(port, "catavs/**", duration, namespace)), duration)
    if as_json:
        print_json(rows)
        return
    for r in rows:
        typer.echo(f"{r['topic']:40s} {r['schema']:28s} {r['count']:6d}  {r['rate_hz']:8.1f} Hz  "
                   f"{r['mean_bytes']:9.0f} B")
    if not rows:
        typer.echo(f"nothing published in {duration:g} s on tcp/127.0.0.1:{port}")


def echo(key: str = typer.Argument(..., help="Key expression, e.g. catavs/arm/controller/features."),
         count: int = typer.Option(None, "-n", "--count", help="Stop after N messages."),
         as_json: bool = typer.Option(False, "--json", help="Plain JSON lines, {\"key\": ..., \"message\": ...} "
                                      "(for jq); default: KEY then the message."),
         port: int = PORT, namespace: str = NAMESPACE) -> None:
    """Print each message on KEY as one line (images: header and byte count) until Ctrl-C or -n.

    Example: catavs echo 'catavs/arm/sim/state' -n 3 --json
    """
    import json

    from catavs.runtime.introspect import samples

    port, namespace = _router(port, namespace)
    for s in samples(port, key, None, namespace, count):
        if as_json:
            typer.echo(json.dumps({"key": s.key, "encoding": s.encoding, "message": _message(s)}))
        else:
            typer.echo(f"{s.key} {s.text()}")


def _message(s):
    """A sample's message as a JSON value, whole (a binary image: its header, data as a byte count)."""
    import json

    from catavs.runtime.introspect import BINARY, parse_encoding

    mime, _ = parse_encoding(s.encoding)
    try:
        if mime == BINARY and len(s.payload) >= 4:
            n = int.from_bytes(s.payload[:4], "little")
            head = json.loads(s.payload[4:4 + n])
            return {**head, "data": f"<{len(s.payload) - 4 - n} bytes>"} if isinstance(head, dict) else head
        return json.loads(s.payload)
    except (ValueError, UnicodeDecodeError):
        return f"<{len(s.payload)} bytes>"


def hz(key: str = typer.Argument(..., help="Key expression."),
       duration: float = typer.Option(None, "--duration", help="Stop after this long (s)."),
       port: int = PORT, namespace: str = NAMESPACE) -> None:
    """Rate of KEY, printed every second: messages/s, mean and max gap."""
    from catavs.runtime.introspect import samples

    port, namespace = _router(port, namespace)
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

    port, namespace = _router(port, namespace)
    rows = live_services(port, namespace)
    if as_json:
        print_json(rows)
        return
    for r in rows:
        c = r["counters"]
        typer.echo(f"{r['name']:22s} {r['state']:9s} received {c.get('received', 0):7d}  "
                   f"published {c.get('published', 0):7d}  dropped {c.get('dropped', 0):5d}"
                   + (f"  superseded {c['superseded']:5d}" if c.get("superseded") else "")
                   + (f"  ticks late {c['ticks_late']:5d}" if c.get("ticks_late") else "")
                   + "".join(f"  {k} {v:.3g}" for k, v in sorted(r.get("figures", {}).items())))
    if not rows:
        typer.echo(f"no live service on tcp/127.0.0.1:{port}")
