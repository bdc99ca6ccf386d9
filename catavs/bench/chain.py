"""One frame's way from the camera to the driver, stage by stage: the services' hop traces
(:class:`catavs.runtime.service.HopTrace`, ``CATAVS_HOP_TRACE``) joined by the frame's timestamp,
for ``catavs bench faults --hop-trace`` (the two-host link; figures printed, never asserted).

Every stamp is ``perf_counter_ns`` (CLOCK_MONOTONIC): one clock for every process of one kernel,
network namespaces included, so the robot's and the base's stamps compare. For each frame that
reached the driver as a command (the chain ``camera -> tracker -> features -> controller ->
driver`` of the frame's timestamp), the stages in order:

* ``view.transit``: the driver's View (the simulated camera's trigger) put to the camera's
  ``recv`` (queueing included: the camera takes views in order);
* ``camera.handle``: the camera's work on the View (render, the tracker's initialisation, image
  encoding, e.g. JPEG; the frame's capture stamp is taken after the render);
* ``camera.publish``: the handle's end to the image's ``put`` starting (the FrameInfo put, the
  image message encoded); likewise every ``<stage>.publish``: up to the put of the message the
  chain follows, so the stages partition the time (a put overlaps the transit that follows it);
* ``image.transit``: the image's ``put`` starting to the tracker's ``recv`` returning it (the
  robot's session and router, the link, the base's router and session, the tracker's receive
  thread waking up, or finishing the frame before);
* ``tracker.decode`` (message checked and decoded), ``tracker.handle`` (image decoding, e.g.
  JPEG, and tracking), ``tracker.publish``;
* ``sites.transit``, ``features.decode``, ``features.handle``, ``features.publish``;
* ``s.transit``, ``controller.decode``, ``controller.handle``, ``controller.publish``;
* ``command.transit``: the command's ``put`` starting to the driver's ``recv`` (back across the
  link), then ``driver.decode``;
* a message handed between members of one process group (:mod:`catavs.runtime.compose`: the
  consumer receives it before the producer's put, which comes after the hand-off) has no publish
  (0) and its ``<hop>.transit`` runs from the producer's handle ending to the consumer's receipt
  (the hand-off, the consumer's lock); such hops are listed in ``handed``;
* ``total``: the camera's handle ending to the driver's decode ending (what the stages after
  ``camera.handle`` add up to); ``view_to_command``: the View's put to the driver's decode
  ending (what the real-time driver's frame-to-command latency measures: it starts the clock
  when it sends the View, so the simulated camera's queue and render are in it).
"""

from __future__ import annotations

import json
from pathlib import Path

from .stats import summary

__all__ = ["CHAIN", "frame_chain"]

#: (service, the key suffix it receives, the key suffix it sends on) along the chain; the
#: driver (simulator) ends it.
CHAIN = (("camera", "/sim/view", "/camera/image"), ("tracker", "/camera/image", "/tracker/sites"),
         ("features", "/tracker/sites", "/features/s"), ("controller", "/features/s", "/controller/command"),
         ("simulator", "/controller/command", None))
_HOP_NAMES = {"/camera/image": "image", "/tracker/sites": "sites", "/features/s": "s",
              "/controller/command": "command"}
_STAGE_NAMES = {"simulator": "driver"}


def _rows(trace_dir: Path) -> dict[str, list]:
    return {p.stem: json.loads(p.read_text(encoding="utf-8")) for p in sorted(trace_dir.glob("*.json"))}


def _service_rows(traces: dict[str, list], service: str) -> list:
    """The rows of the trace whose name is ``service`` or starts with it (``controller-arm``)."""
    for name, rows in traces.items():
        if name == service or name.startswith(service + "-"):
            return rows
    return []


def frame_chain(trace_dir: str | Path) -> dict:
    """``{"frames": n, "handed": [hop, ...], "stages": {stage: summary in us}}`` over the run-phase frames (the driver's
    run Views) whose command reached the driver (module doc). A stamp seen twice keeps its last row
    (a teach frame shares its stamp with a run frame; the run's come later)."""
    traces = _rows(Path(trace_dir))
    recv: dict[str, dict[int, list]] = {}
    put: dict[str, dict[int, list]] = {}
    views = {stamp: t for kind, key, stamp, phase, *t in _service_rows(traces, "simulator")
             if kind == "put" and key.endswith("/sim/view") and phase == "run"}  # the run's frames
    for service, in_suffix, out_suffix in CHAIN:
        recv[service], put[service] = {}, {}
        for kind, key, stamp, _phase, *t in _service_rows(traces, service):
            if stamp is None:
                continue
            if kind == "recv" and key.endswith(in_suffix):
                recv[service][stamp] = t
            elif kind == "put" and out_suffix is not None and key.endswith(out_suffix):
                put[service][stamp] = t
    stages: dict[str, list] = {}

    def add(name: str, value: int) -> None:
        stages.setdefault(name, []).append(value)

    frames, handed = 0, set()
    for stamp in sorted(views):
        if not all(stamp in recv[s] for s, *_ in CHAIN) or not all(stamp in put[s] for s, _, o in CHAIN if o):
            continue  # not commanded (a frame the tracker dropped for a newer one), or not traced
        frames += 1
        add("view.transit", recv["camera"][stamp][0] - views[stamp][1])
        for i, (service, _, out_suffix) in enumerate(CHAIN):
            name = _STAGE_NAMES.get(service, service)
            t_recv, t_decoded, t_handled, _ = recv[service][stamp]
            if i > 0:
                add(f"{name}.decode", t_decoded - t_recv)
            if out_suffix is None:
                continue
            add(f"{name}.handle", t_handled - t_decoded)
            t_put, t_next = put[service][stamp][1], recv[CHAIN[i + 1][0]][stamp][0]
            if t_next < t_put:  # handed in one process before its put (a process group): no publish, no hop
                add(f"{name}.publish", 0)
                add(f"{_HOP_NAMES[out_suffix]}.transit", t_next - t_handled)
                handed.add(_HOP_NAMES[out_suffix])
            else:
                add(f"{name}.publish", t_put - t_handled)
                add(f"{_HOP_NAMES[out_suffix]}.transit", t_next - t_put)
        add("total", recv["simulator"][stamp][1] - recv["camera"][stamp][2])
        add("view_to_command", recv["simulator"][stamp][1] - views[stamp][1])
    return {"frames": frames, "handed": sorted(handed),
            "stages": {k: summary(v, unit="us", scale=1e-3, count=False) for k, v in stages.items()}}
