"""Composed services: several services in one process, a message handed between them as an object.

ROS 2's answer to per-hop latency is *composition* (several nodes in one component container,
intra-process communication); this is catavs's. A launch file's ``process: <group>`` field
(:mod:`catavs.runtime.launch`) runs the entries of one group in ONE child process,
``catavs service-group``, which calls :func:`run_group`:

- One Zenoh client session for the whole group. Every member keeps its own name, liveliness token,
  status (``catavs/@control/status/<name>``) and counters, run by
  :func:`catavs.runtime.service.run_service` on that session in a thread of its own; so
  ``catavs status`` shows the same services as when they run apart.
- **Hand-off.** When a member publishes on a key that another member's input key expression
  matches, the message object is handed to that member's ``handle`` directly: in the producer's
  thread, synchronously, under the consumer's lock (the consumer's outputs are handed on the same
  way, then put). No encoding, no decoding, no hop. The consumer counts it as ``received``,
  ``handed`` and ``handed:<key>``; a message of a class the input does not take is dropped
  (``dropped.wrong_schema``), one whose ``handle`` raises counts ``handler_error``, exactly as a
  sample from Zenoh would.
- **The hand-off goes first**, then the message is encoded and put on Zenoh for outside
  subscribers (recorder, viewer, ``catavs status``, the bench's observer): camera -> tracker ->
  features -> controller in one group puts the command on Zenoh before the estimate, the sites and
  the image are encoded. Outside subscribers therefore see a step's messages in another order
  across keys (each key keeps its own order).
- **Not twice.** Members subscribe with ``allowed_origin=Locality.REMOTE`` and publish with
  ``allowed_destination=Locality.REMOTE`` (eclipse-zenoh 1.x): what a member puts never comes back
  into the group through Zenoh; what other processes put arrives as before.
- **Unmatched outputs are not put.** An output whose publisher has no matching subscriber outside
  the group (``Publisher.matching_status``, ~1 us) is neither encoded nor put, counted
  ``unmatched`` and ``unmatched:<key>`` (it was still handed and is still counted as published).
  A subscriber that appears later gets the next message, as Zenoh would give it.
- **No cycles.** Data flows one way: a group whose members' declared outputs and inputs form a
  cycle (e.g. the simulator with the camera and the controller) is refused (:class:`CatavsError`,
  one line). Only declared outputs are handed: an output a member does not declare in ``outputs``
  is only put (counted ``undeclared:<key>``), since it could lead back to a member on the chain,
  whose lock this thread holds. A hand-off that would still re-enter a member on the current chain
  is dropped and counted at the consumer (``dropped.handoff_cycle``), never waited for.
- **Newest wins at the group's external inputs.** A consumer's ``newest_only`` key that is handed
  within the group (the tracker's camera image) moves up to the producer's exact input keys (the
  camera's view): a group that cannot keep up skips the oldest views waiting, counted
  ``superseded``, never a queue; the producer's ``Service.supersedable`` keeps what must not be
  skipped (the camera: teach Views and a phase's first View, which carries the tracker's
  initialisation).
- A member that sets ``done``, or one that fails, stops the whole group (one process, one exit).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import zenoh

from catavs.errors import CatavsError
from catavs.schemas.base import Message

from .service import Service, _classes, _Runner, run_service

__all__ = ["Group", "check_acyclic", "run_group"]


def _matches(key_expr: str, key: str) -> bool:
    return zenoh.KeyExpr(key_expr).intersects(zenoh.KeyExpr(key))


def _edges(services: Sequence[Service]) -> dict[int, set[int]]:
    """Member i -> member j when one of i's declared outputs matches one of j's input key expressions."""
    return {i: {j for j, c in enumerate(services) for expr, _ in c.inputs
                if any(_matches(expr, key) for key in p.outputs)} for i, p in enumerate(services)}


def check_acyclic(services: Sequence[Service], group: str = "group") -> None:
    """CatavsError (one line, naming the cycle) if the members' declared outputs and inputs form a
    cycle (a member feeding itself included)."""
    edges = _edges(services)
    state: dict[int, int] = {}  # 1: on the current path, 2: done

    def visit(i: int, path: list[int]) -> None:
        state[i] = 1
        for j in sorted(edges[i]):
            if state.get(j) == 1:
                names = [services[k].name for k in path[path.index(j):]] + [services[j].name]
                raise CatavsError(f"process group {group}: its services form a cycle ({' -> '.join(names)}); "
                                  "data must flow one way: run one of them in another process")
            if j not in state:
                visit(j, [*path, j])
        state[i] = 2

    for i in range(len(services)):
        if i not in state:
            visit(i, [i])


class Group:
    """The members of one process group and the routes between them (module doc). Builds one
    :class:`~catavs.runtime.service._Runner` per member on ``session``; :meth:`hand_off` is what a
    member's runner calls before putting an output."""

    def __init__(self, name: str, services: Sequence[Service], session: zenoh.Session) -> None:
        names = [s.name for s in services]
        if len(set(names)) != len(names):
            raise CatavsError(f"process group {name}: service names must be unique ({', '.join(names)})")
        check_acyclic(services, name)
        self.name, self.services = name, list(services)
        self._routes: dict[str, list[tuple[_Runner, tuple[type[Message], ...]]]] = {}
        self._route_lock = threading.Lock()
        self._chain = threading.local()  # the runners of the hand-off chain on this thread
        self._newest_upstream()
        self.runners = [_Runner(s, session, group=self) for s in self.services]

    def _newest_upstream(self) -> dict[str, list[str]]:
        """Newest wins at the group's external inputs (module doc); the keys moved, per member."""
        edges = _edges(self.services)
        moved: dict[str, list[str]] = {}
        for i, producer in enumerate(self.services):
            handed_newest = any(key in self.services[j].newest_only for j in edges[i] for key in producer.outputs)
            if handed_newest:
                exact = [expr for expr, _ in producer.inputs if "*" not in expr and "$" not in expr]
                moved[producer.name] = [k for k in exact if k not in producer.newest_only]
                producer.newest_only = [*producer.newest_only, *moved[producer.name]]
        return moved

    def routes(self, key: str) -> list[tuple[_Runner, tuple[type[Message], ...]]]:
        """The members (runner, classes taken) whose input key expressions match ``key`` (cached)."""
        found = self._routes.get(key)
        if found is None:
            found = [(r, _classes(spec)) for r in self.runners for expr, spec in r.service.inputs
                     if _matches(expr, key)]
            with self._route_lock:
                self._routes[key] = found
        return found

    def hand_off(self, producer: _Runner, key: str, message: Message) -> None:
        """Hand ``message`` (published by ``producer`` on ``key``) to every member whose input
        matches it, synchronously, each under its own lock (module doc)."""
        routes = self.routes(key)
        if not routes:
            return
        chain = getattr(self._chain, "runners", None)
        if chain is None:
            chain = self._chain.runners = []
        chain.append(producer)
        try:
            for consumer, classes in routes:
                _take(consumer, key, message, classes, chain)
        finally:
            chain.pop()


def _take(consumer: _Runner, key: str, message: Message, classes: tuple[type[Message], ...],
          chain: list[_Runner]) -> None:
    """``consumer`` handles ``message`` handed on ``key``: counted as Zenoh samples are (module doc)."""
    service = consumer.service
    if consumer in chain:  # this thread holds its lock already (never taken twice: a Lock would deadlock)
        consumer.counters["received"] += 1
        consumer.drop(key, "handoff_cycle", f"handed back along {' -> '.join(r.service.name for r in chain)}")
        return
    with consumer.lock:
        consumer.counters["received"] += 1
        if key in service.ignored:
            consumer.counters["ignored"] += 1
            consumer.counters[f"ignored:{key}"] += 1
            return
        if not isinstance(message, classes):
            consumer.drop(key, "wrong_schema", f"handed a {type(message).__name__}; this input takes "
                          f"{', '.join(c.__name__ for c in classes)}")
            return
        consumer.counters["handed"] += 1
        consumer.counters[f"handed:{key}"] += 1
        consumer.dispatch(key, message)  # a bug in handle must not stop the group: counted there


def run_group(name: str, services: Sequence[Service], connect_port: int, stop_event, namespace: str | None = None,
              *, config: zenoh.Config | None = None, status_period_s: float = 1.0,
              wait_timeout_s: float = 60.0) -> dict[str, dict[str, int]]:
    """Run ``services`` as process group ``name`` on the router at ``tcp/127.0.0.1:<connect_port>``
    (or the client ``config``) until ``stop_event`` is set, a member sets ``done`` or one fails
    (then CatavsError naming it); returns each member's final counters (module doc)."""
    from .config import loopback, zenoh_config

    if not services:
        raise CatavsError(f"process group {name}: no services")
    if config is None:
        config = zenoh_config("client", connect=[loopback(connect_port)], namespace=namespace)
    failures: list[str] = []
    with zenoh.open(config) as session:
        group = Group(name, services, session)
        results: dict[str, dict[str, int]] = {}

        def member(runner: _Runner) -> None:
            try:
                results[runner.service.name] = run_service(runner.service, connect_port, stop_event, namespace,
                                                           status_period_s=status_period_s,
                                                           wait_timeout_s=wait_timeout_s, runner=runner)
            except BaseException as exc:  # noqa: BLE001  (reported by the group's thread, which raises)
                failures.append(f"{runner.service.name}: {exc}")
            finally:
                stop_event.set()  # one member done or failed: the group stops

        threads = [threading.Thread(target=member, args=(r,), name=f"{name}-{r.service.name}", daemon=True)
                   for r in group.runners]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    if failures:
        raise CatavsError(f"process group {name}: {failures[0]}")
    return results
