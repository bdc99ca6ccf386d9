"""The shipped two-host example deployment (``examples/arm-two-hosts.yaml``) as a manifest dict,
and written to a folder with its certificates and users (tests and ``catavs bench faults``)."""

from __future__ import annotations

from pathlib import Path

import yaml

from .netns import ADDRESSES

__all__ = ["EXAMPLE", "example_manifest", "write_manifest"]

EXAMPLE = Path(__file__).resolve().parent / "examples" / "arm-two-hosts.yaml"


def example_manifest(blackbox: bool = True, **changes) -> dict:
    """The shipped two-host manifest as a dict, with a recorder on the robot (``blackbox``: what the
    robot saw, link or not) and top-level ``changes``."""
    m = yaml.safe_load(EXAMPLE.read_text(encoding="utf-8"))
    if blackbox:
        m["hosts"]["robot"]["services"].append({"name": "blackbox", "service": "recorder",
                                                "params": {"out": "robot.mcap"}})
    m.update(changes)
    return m


def write_manifest(d: Path, m: dict | None = None, certs: bool = True) -> Path:
    """Write ``m`` (default: :func:`example_manifest`) as ``d/manifest.yaml``, with its certificates
    and users unless ``certs`` is False."""
    from catavs.deploy.certs import make_certs
    from catavs.deploy.manifest import load_manifest
    from catavs.deploy.users import make_users

    d.mkdir(parents=True, exist_ok=True)
    path = d / "manifest.yaml"
    path.write_text(yaml.safe_dump(m or example_manifest()), encoding="utf-8")
    if certs:
        mf, base = load_manifest(path)
        make_certs(base / mf.link.certs, ADDRESSES)
        make_users(base / mf.link.certs, mf)
    return path
