"""``catavs scenarios``, ``catavs sim``."""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import typer

from catavs.cli.output import print_json, print_summary, progress_bar
from catavs.errors import CatavsError


class Features(str, Enum):
    exact = "exact"
    sampled = "sampled"
    image = "image"


def scenarios() -> None:
    """List the built-in scenarios, one line each.

    Example: catavs scenarios
    """
    from importlib import resources

    import yaml

    folder = resources.files("catavs") / "scenarios"  # read as YAML only: no model, no numpy (fast)
    for f in sorted((p for p in folder.iterdir() if p.name.endswith(".yaml")), key=lambda p: p.name[:-5]):
        typer.echo(f"{f.name[:-5]:31s} {(yaml.safe_load(f.read_text()) or {}).get('description', '')}")


def _writable_dir(path: Path, what: str) -> None:
    """Create a directory for outputs; one clear error if that is impossible."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CatavsError(f"{what} {path}: cannot create the directory ({err.strerror})") from None


def with_max_steps(scenario, max_steps: int | None):
    """``scenario`` stopped after ``max_steps`` control steps: the arm's step budget; the Pioneer's
    run length, ``distance_m``, capped at ``max_steps · v · dt`` (it ends by distance)."""
    from catavs.runner.robots import robot_for

    return scenario if max_steps is None else robot_for(scenario).cut(scenario, max_steps)


def run_and_report(name: str, features: Features | None, seed: int | None, out: Path | None,
                   report: Path | None, as_json: bool, max_steps: int | None = None) -> dict:
    from catavs.runner import simulate
    from catavs.scenario import load_scenario

    scenario = with_max_steps(load_scenario(name), max_steps)
    with progress_bar(f"sim {scenario.name}", enabled=not as_json) as progress:
        result = simulate(scenario, features.value if features else None, seed, progress)
    summary = result.summary()
    if out is not None:
        from catavs.recording.runs import write_run

        _writable_dir(out.parent, "--out")
        counts = write_run(result, out)
        summary["recording"] = str(out)
        summary["recorded_messages"] = sum(counts.values())
    if report is not None:
        from catavs.report import write_report

        _writable_dir(report, "--report")
        paths = write_report(result, report)
        summary["report"] = [str(p) for p in paths]
    if as_json:
        print_json(summary)
    else:
        print_summary(f"catavs sim {scenario.name}", summary)
    return summary


def sim(
    scenario: str = typer.Argument(..., help="A built-in scenario (see `catavs scenarios`) or a YAML/JSON file."),
    features: Features = typer.Option(None, "--features", help="Feature model (default: the scenario's)."),
    seed: int = typer.Option(None, "--seed", min=0, help="Random seed (default: the scenario's)."),
    out: Path = typer.Option(None, "--out", help="Write the run to this MCAP file."),
    report: Path = typer.Option(None, "--report", help="Write PNG plots into this directory."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
    max_steps: int = typer.Option(None, "--max-steps", min=1, help="Stop after this many control steps "
                                  "(the arm's step budget; the Pioneer's distance capped to match)."),
) -> None:
    """Simulate a scenario to convergence (or its step limit) and print a summary.

    Example: catavs sim arm-eye-in-hand --features exact --report reports/eih --out runs/eih.mcap
    """
    summary = run_and_report(scenario, features, seed, out, report, as_json, max_steps)
    if not summary["converged"]:
        raise typer.Exit(1)

