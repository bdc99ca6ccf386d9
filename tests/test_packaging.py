"""The installed package list matches the folders on disk; nothing generic lands at top level."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_package_list_matches_folders():
    cfg = _pyproject()["tool"]["setuptools"]
    mapping = cfg["package-dir"]
    listed = set(cfg["packages"])
    on_disk = set()
    for name, folder in mapping.items():
        base = ROOT / folder
        for init in base.rglob("__init__.py"):
            if any(part.startswith(".") or part == "__pycache__" for part in init.parts):
                continue
            rel = init.parent.relative_to(base).parts
            on_disk.add(".".join([name, *rel]))
    # data folders ship as packages without __init__.py (setuptools warns about data folders
    # that are not listed); each has its package-data entry and is a folder on disk
    data = set(cfg["package-data"]) - on_disk
    for pkg in data:
        parent, _, leaf = pkg.rpartition(".")
        while parent not in mapping:
            parent, _, up = parent.rpartition(".")
            leaf = f"{up}/{leaf}"
        folder = ROOT / mapping[parent] / leaf
        assert folder.is_dir() and not (folder / "__init__.py").exists(), pkg
    assert listed == on_disk | data


def test_no_generic_top_level_modules(tmp_path):
    """Outside the repository (cwd not on sys.path) only the catavs namespace is importable."""
    code = ("import importlib.util as u, json; "
            "print(json.dumps({m: u.find_spec(m) is not None for m in ('services', 'cli', 'schemas')}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         check=True, env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert json.loads(out.stdout) == {"services": False, "cli": False, "schemas": False}


def test_namespaced_packages_import():
    import catavs.cli
    import catavs.schemas
    import catavs.services

    assert Path(catavs.cli.__file__).parent == ROOT / "cli"
    assert Path(catavs.services.__file__).parent == ROOT / "services"
    assert Path(catavs.schemas.__file__).parent == ROOT / "schemas"
