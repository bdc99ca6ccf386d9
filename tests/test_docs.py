"""The README and docs/: every shell block marked ``bash runnable`` runs (and fails the test when it
breaks), links resolve inside the repository, commands can be pasted as they are written."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```([^\n]*)\n(.*?)^```", re.S | re.M)


def _blocks(marker: str | None = None) -> list[tuple[str, str, str]]:
    """(id "page:line", info string, text) of every fenced block (with ``marker`` in its info string)."""
    out = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for m in FENCE.finditer(text):
            info = m.group(1).strip()
            if marker is None or marker in info.split():
                line = text[: m.start()].count("\n") + 1
                out.append((f"{page.relative_to(ROOT)}:{line}", info, m.group(2)))
    return out


RUNNABLE = _blocks("runnable")


def test_there_are_runnable_blocks_and_the_quickstart_is_not_one():
    assert len(RUNNABLE) >= 5
    readme = (ROOT / "README.md").read_text()
    quick = [b for b in _blocks() if b[0].startswith("README.md") and "make demo" in b[2]]
    assert quick and all("runnable" not in info.split() for _, info, _ in quick)
    assert "make test" in quick[0][2]
    assert len(readme.splitlines()) <= 200


@pytest.mark.parametrize("where,info,script", RUNNABLE, ids=[b[0] for b in RUNNABLE])
def test_runnable_block(tmp_path, where, info, script):
    """Run with bash -euo pipefail from the repository's root, the installed catavs first on PATH,
    a throw-away run registry, config and temporary folder."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
           "CATAVS_RUN_REGISTRY": str(tmp_path / "registry"), "XDG_CONFIG_HOME": str(tmp_path / "config"),
           "TMPDIR": str(tmp_path)}
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f"{where} failed ({proc.returncode}):\n{script}\n--- stderr:\n{proc.stderr[-3000:]}"


def test_links_stay_inside_the_repository_and_resolve():
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        assert "../shared" not in text, page
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
            if re.match(r"[a-z]+://", target):
                continue
            assert (page.parent / target).resolve().exists(), (page.name, target)
            assert (page.parent / target).resolve().is_relative_to(ROOT), (page.name, target)


def test_shell_blocks_can_be_pasted():
    """No alternatives written with | inside a command (pasted, they run pipelines), no [optional] parts."""
    for where, info, text in _blocks():
        if info.split()[:1] not in (["sh"], ["bash"]):
            continue
        for line in text.splitlines():
            code = line.split("  #", 1)[0]
            assert not re.search(r"\bcatavs\b[^|#]*\|\s*catavs\b", code), (where, line)
            assert not re.search(r"--\w[\w-]*\s+\w+\|\w+", code), (where, line)
            assert not re.search(r"\s\[--", code), (where, line)
