"""``catavs view``: a Foxglove live view of the router's topics; ``--view`` helpers for demo, up, replay."""

from __future__ import annotations

import threading
from contextlib import contextmanager
from pathlib import Path

import typer

__all__ = ["VIEW", "VIEW_PORT", "live_view", "view"]

VIEW = typer.Option(False, "--view", help="Serve a Foxglove live view on ws://127.0.0.1:8765 meanwhile.")
VIEW_PORT = typer.Option(8765, "--view-port", help="Port of the live view (with --view).")


def view(
    port: int = typer.Option(8765, "--port", help="WebSocket port on 127.0.0.1 (Foxglove: ws://127.0.0.1:PORT)."),
    router_port: int = typer.Option(7447, "--router-port", "-r", help="Zenoh router port on 127.0.0.1."),
    namespace: str = typer.Option(None, "--namespace", help="Zenoh namespace."),
    topics: list[str] = typer.Option(None, "--topics", help="Key expressions to relay (default: catavs/**)."),
    image_rate: float = typer.Option(10.0, "--image-rate", help="Images to the viewer per second, per topic."),
    image_scale: float = typer.Option(0.5, "--image-scale", help="Scale of the images to the viewer (0.05-1)."),
    max_rate: float = typer.Option(30.0, "--max-rate", help="Other messages to the viewer per second, per topic."),
    layout: Path = typer.Option(None, "--layout", help="Write the Foxglove layout to FILE and exit."),
    scenario: str = typer.Option(None, "--scenario", help="The run's scenario, for a view started mid-run."),
) -> None:
    """Serve the router's topics, a 3-D scene, transforms and image overlays to Foxglove until Ctrl-C.

    Example: catavs view --router-port 7447   (then open ws://127.0.0.1:8765 in Foxglove)
    """
    if layout is not None:
        from catavs.view.layout import write_layout

        write_layout(layout)
        typer.echo(f"wrote the Foxglove layout to {layout} (Foxglove: Layouts > Import from file)", err=True)
        return
    from catavs.runtime.router import wait_for_router
    from catavs.view.server import run_view

    scenarios = [_scenario(scenario)] if scenario else None
    wait_for_router(router_port, timeout_s=3.0)
    counters = run_view(router_port, port=port, namespace=namespace, topics=topics or None,
                        image_rate_hz=image_rate, image_scale=image_scale, scenarios=scenarios, max_rate_hz=max_rate,
                        on_start=lambda v: typer.echo(f"live view on ws://127.0.0.1:{v.port}; Ctrl-C stops", err=True))
    typer.echo(f"relayed {counters.get('sent', 0)} messages", err=True)


def _scenario(name: str):
    from catavs.scenario import load_scenario

    return load_scenario(name)


@contextmanager
def live_view(enabled: bool, router_port: int | None = None, port: int = 8765, namespace: str | None = None,
              scenario=None):
    """``--view``: a :class:`~catavs.view.server.LiveView` for the ``with`` block (None if not enabled).

    With ``router_port`` None the view starts at the first ``start(router_port)`` call (a launch's
    router port is known only once it runs)."""
    if not enabled:
        yield None
        return
    from catavs.view.server import LiveView

    holder = _LazyView(LiveView, port, namespace, [scenario] if scenario is not None else None)
    if router_port is not None:
        holder.start(router_port)
    try:
        yield holder
    finally:
        holder.stop()


class _LazyView:
    def __init__(self, cls, port, namespace, scenarios) -> None:
        self._cls, self._port, self._namespace, self._scenarios = cls, port, namespace, scenarios
        self._view = None
        self._lock = threading.Lock()

    def start(self, router_port: int) -> None:
        with self._lock:
            if self._view is None:
                view = self._cls(router_port, port=self._port, namespace=self._namespace, scenarios=self._scenarios)
                view.start()
                self._view = view
                typer.echo(f"live view on ws://127.0.0.1:{view.port}", err=True)

    def during(self, launch, step: int) -> None:
        """For :func:`catavs.runtime.run.run_launch`'s ``during``: start once the router is up."""
        self.start(launch.port)

    def stop(self) -> None:
        if self._view is not None:
            self._view.stop()

