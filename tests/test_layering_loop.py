"""The loop's layering rules, read from the code (every import, those inside functions included):
the image package imports nothing of the pipeline (the stages sit above the image processing),
the stages know no robot registry, and the robot switch is written once, in the registry."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in ``path``, relative ones resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def _violations(folder: str, forbidden: tuple[str, ...]) -> list[str]:
    bad = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        for line, mod in _imports(path):
            if any(mod == f or mod.startswith(f + ".") for f in forbidden):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    return bad


def test_image_does_not_import_pipeline():
    assert _violations("catavs/image", ("catavs.pipeline", "catavs.runner")) == []


def test_stages_do_not_import_the_registry_the_services_or_the_cli():
    assert _violations("catavs/pipeline", ("catavs.runner", "catavs.services", "services", "cli")) == []


def test_the_import_scan_sees_imports_inside_functions(tmp_path, monkeypatch):
    """The rule cannot pass by not looking: an import hidden in a function is found."""
    pkg = tmp_path / "catavs" / "image"
    pkg.mkdir(parents=True)
    (pkg / "x.py").write_text("def f():\n    from ..pipeline import loop\n    import catavs.pipeline.scene\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    assert len(_violations("catavs/image", ("catavs.pipeline",))) == 3


def test_the_robot_switch_is_written_once():
    """No ``isinstance(..., ArmScenario / PioneerScenario)`` or ``"arm" if ... else "pioneer"``
    outside the registry (catavs/runner/robots.py) in the library, the services and the CLI."""
    switch = re.compile(r"isinstance\([^)]*(ArmScenario|PioneerScenario)|\"arm\" if .* else \"pioneer\"")
    bad = []
    for folder in ("catavs", "services", "cli"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path == ROOT / "catavs" / "runner" / "robots.py":
                continue
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                if switch.search(line):
                    bad.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert bad == []
