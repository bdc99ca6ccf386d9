"""Where one hop's time goes: the services' hop traces (:class:`catavs.runtime.service.HopTrace`,
``CATAVS_HOP_TRACE``) reduced to a table, for ``catavs bench loop --hop-trace`` (figures printed,
never asserted).

Per key a service receives (``"<service> <- <key>"``), over the run-phase messages:

* ``transit``: from the sender's ``put`` starting to the receiver's ``recv`` returning the sample
  (Zenoh: the sender's session, the router, the receiver's session, the receiving thread's wake-up);
  both stamps are ``perf_counter_ns`` (CLOCK_MONOTONIC) of the same host;
* ``decode``: the payload copied, checked and decoded (pydantic) in the receiver;
* ``handle``: the service's own work;
* ``publish``: encoding and putting every output of that message.

Per key a service sends (``"<service> -> <key>"``): ``encode`` (JSON, or header + bytes) and ``put``
(the call: it returns once Zenoh took the message; on a loaded machine the sender may be descheduled
in it while the receivers run, so it can outlast the transit).
"""

from __future__ import annotations

import json
from pathlib import Path

from .stats import summary

__all__ = ["hop_table"]


def _us(samples) -> dict:
    return summary(samples, unit="us", scale=1e-3)


def hop_table(trace_dir: str | Path) -> dict:
    """``{"received": {"<service> <- <key>": {transit, decode, handle, publish}}, "sent": {"<service>
    -> <key>": {encode, put}}}`` (each a :func:`~catavs.bench.stats.summary` in us) from the
    ``<service>.json`` traces in ``trace_dir``; run-phase messages and those without a phase."""
    traces = {p.stem: json.loads(p.read_text(encoding="utf-8")) for p in sorted(Path(trace_dir).glob("*.json"))}
    puts: dict[tuple, list[list[int]]] = {}
    sent: dict[str, dict[str, list]] = {}
    for name, rows in traces.items():
        for kind, key, stamp, phase, *t in rows:
            if kind != "put" or phase not in ("run", ""):
                continue
            puts.setdefault((key, stamp, phase), []).append(t)  # teach images share run step 0's stamp
            s = sent.setdefault(f"{name} -> {key}", {"encode": [], "put": []})
            s["encode"].append(t[1] - t[0])
            s["put"].append(t[2] - t[1])
    received: dict[str, dict[str, list]] = {}
    for name, rows in traces.items():
        for kind, key, stamp, phase, *t in rows:
            if kind != "recv" or phase not in ("run", ""):
                continue
            r = received.setdefault(f"{name} <- {key}", {"transit": [], "decode": [], "handle": [], "publish": []})
            before = [p[1] for p in puts.get((key, stamp, phase), ()) if p[1] <= t[0]]  # the latest put before it
            r["transit"].append(t[0] - max(before) if before else None)
            r["decode"].append(t[1] - t[0])
            r["handle"].append(t[2] - t[1])
            r["publish"].append(t[3] - t[2])
    return {"received": {k: {m: _us(v) for m, v in d.items()} for k, d in received.items()},
            "sent": {k: {m: _us(v) for m, v in d.items()} for k, d in sent.items()}}
