"""Bounded scenarios (issue 12, item 9): a scenario with 10,000 lines ran silently for minutes;
now it is a one-line error before anything runs, as is a scenario file over 1 MB."""

from __future__ import annotations

import subprocess
import sys

import yaml

from catavs.scenario import MAX_SCENARIO_BYTES, load_scenario, scenario_to_json


def _big(tmp_path, n_lines: int):
    import json

    data = json.loads(scenario_to_json(load_scenario("arm-eye-in-hand")))
    data["lines"] = [data["lines"][i % len(data["lines"])] for i in range(n_lines)]
    path = tmp_path / "big.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_10000_line_scenario_is_one_line_and_exit_2(tmp_path):
    path = _big(tmp_path, 10_000)
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "sim", str(path), "--features", "exact"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "10000 lines: at most 64" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_huge_scenario_file_is_refused_unread(tmp_path):
    path = tmp_path / "huge.yaml"
    path.write_text("kind: arm\n" + "#" * MAX_SCENARIO_BYTES)
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "sim", str(path)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2 and "at most 1 MB" in proc.stderr, proc.stderr
