"""One port story: the routers ``catavs up``, ``demo``, ``launch``, ``dataset`` and ``router``
start are written to a run registry that ``topic``, ``topics``, ``echo``, ``hz``, ``status``,
``record`` and ``param`` read, so that after ``catavs up FILE`` a plain ``catavs topic list``
finds the run.

The registry is a folder of small JSON files, one per running command (``<pid>.json``: port,
namespace, what runs), in ``$CATAVS_RUN_REGISTRY``, else ``$XDG_RUNTIME_DIR/catavs/runs``, else
``~/.cache/catavs/runs``. An entry whose process is gone is ignored and removed. Without a live
entry the verbs use :data:`DEFAULT_PORT` (the port ``catavs router`` listens on by default).
``--port`` always wins.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

__all__ = ["DEFAULT_PORT", "Registered", "current_run", "registry_dir", "resolve"]

DEFAULT_PORT = 7447


def registry_dir() -> Path:
    if os.environ.get("CATAVS_RUN_REGISTRY"):
        return Path(os.environ["CATAVS_RUN_REGISTRY"])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "catavs" / "runs"
    return Path.home() / ".cache" / "catavs" / "runs"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def current_run() -> dict | None:
    """The newest live entry of the registry, or None (dead entries are removed)."""
    folder = registry_dir()
    best = None
    for f in folder.glob("*.json") if folder.is_dir() else ():
        try:
            entry = json.loads(f.read_text())
            pid = int(entry["pid"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if not _alive(pid):
            f.unlink(missing_ok=True)
            continue
        if best is None or entry.get("started", 0) > best.get("started", 0):
            best = entry
    return best


def resolve(port: int | None, namespace: str | None) -> tuple[int, str | None]:
    """The router to talk to: ``--port`` if given, else the newest registered run's, else 7447;
    the namespace likewise (a given ``--namespace`` wins)."""
    if port is not None:
        return port, namespace
    run = current_run()
    if run is None:
        return DEFAULT_PORT, namespace
    return int(run["port"]), namespace if namespace is not None else run.get("namespace")


class Registered:
    """A context manager: this process's router ``port`` is in the registry while inside."""

    def __init__(self, port: int, what: str, namespace: str | None = None, params: dict | None = None) -> None:
        """``params``: service name -> the parameters it was started with (``catavs param``)."""
        self.entry = {"pid": os.getpid(), "port": int(port), "namespace": namespace, "what": what,
                      "started": time.time(), **({"params": params} if params is not None else {})}
        self.path = registry_dir() / f"{os.getpid()}.json"

    def __enter__(self) -> Registered:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.entry, default=str))
            tmp.replace(self.path)
        except OSError:  # no writable registry: the verbs then need --port; not worth failing a run
            pass
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.path.unlink(missing_ok=True)
        except OSError:
            pass
