"""``catavs study convergence``: batched robustness study (beyond the paper)."""

from __future__ import annotations

from pathlib import Path

import typer

from catavs.cli.output import print_json, progress_bar, stdout

app = typer.Typer(help="Studies beyond the paper.", no_args_is_help=True)


@app.command("convergence")
def convergence(
    scenario: str = typer.Argument(..., help="An arm scenario (built-in name or file)."),
    samples: int = typer.Option(1000, "--samples", min=1, help="Number of random runs."),
    seed: int = typer.Option(0, "--seed", min=0),
    steps: int = typer.Option(1500, "--steps", min=1, help="Control steps per run."),
    max_scale: float = typer.Option(2.0, "--max-scale", help="Initial displacement up to this x the scenario's."),
    focal_error: float = typer.Option(0.2, "--focal-error", help="Relative focal-length error, uniform +-."),
    center_error_px: float = typer.Option(20.0, "--center-error-px", help="Principal-point error, uniform +- px."),
    direction_error: float = typer.Option(0.2, "--direction-error", help="Line-direction error amplitude."),
    h_error: float = typer.Option(0.3, "--h-error", help="Relative error on line distances h."),
    feature_set: str = typer.Option("paper", "--feature-set",
                                    help="Comma-separated feature sets, side by side on the same draws: "
                                    "paper,sphere,invariant."),
    interaction: str = typer.Option("desired", "--interaction",
                                    help="Comma-separated: where L_hat is taken (desired, current, mean; "
                                    "hybrid: sphere only, mean within 90 deg of the goal, current past; "
                                    "planned: a reference s*(t) along a planned pose path, with feedforward)."),
    plot: Path = typer.Option(None, "--plot", help="Write the convergence plot (PNG) here; with several "
                              "sets or models, their converged fractions side by side."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Fraction of runs that converge against initial displacement and each error, per feature set.

    Example: catavs study convergence arm-eye-in-hand --samples 2000 --feature-set paper,sphere --plot reports/study.png
    """
    from catavs.errors import CatavsError
    from catavs.scenario import load_scenario
    from catavs.study import run_convergence_study, study_table, write_study_plot

    sets = [f.strip() for f in feature_set.split(",") if f.strip()]
    from catavs.feature_sets import STUDY_FEATURE_SETS

    bad = [f for f in sets if f not in STUDY_FEATURE_SETS]
    if not sets or bad:
        raise CatavsError(f"--feature-set: unknown feature set {', '.join(bad) or '(none)'} "
                          f"(use {', '.join(STUDY_FEATURE_SETS)})")
    models = [m.strip() for m in interaction.split(",") if m.strip()]
    from catavs.study import STUDY_INTERACTIONS

    bad = [m for m in models if m not in STUDY_INTERACTIONS]
    if not models or bad:
        raise CatavsError(f"--interaction {interaction}: the batched study implements "
                          f"{', '.join(STUDY_INTERACTIONS)} "
                          "(use catavs sim with control.interaction: estimated for the online depths)")
    if "hybrid" in models and any(f != "sphere" for f in sets):
        raise CatavsError("--interaction hybrid is the sphere set's: use --feature-set sphere")
    if "planned" in models and "invariant" in sets:
        raise CatavsError("--interaction planned is implemented for the paper and sphere sets, not invariant")
    sc = load_scenario(scenario)
    results = {}
    for fs in sets:
        for model in models:
            key = fs if len(models) == 1 else f"{fs}/{model}"
            with progress_bar(f"study {sc.name} ({key})", enabled=not as_json) as progress:
                results[key] = run_convergence_study(sc, samples, seed, max_scale, focal_error, center_error_px,
                                                     direction_error, h_error, steps, progress=progress,
                                                     feature_set=fs, interaction=model)
    if plot is not None:
        plot.parent.mkdir(parents=True, exist_ok=True)
        if len(results) == 1:
            write_study_plot(next(iter(results.values())), plot)
        else:
            from catavs.study import write_comparison_plot

            write_comparison_plot(results, plot)
    if as_json:
        print_json({"scenario": sc.name, "samples": samples, "seed": seed, "steps": steps,
                    "feature_sets": {fs: {"summary": r.summary(), "rows": study_table(r)} for fs, r in results.items()},
                    **({"rows": study_table(next(iter(results.values()))),
                        "summary": next(iter(results.values())).summary()} if len(results) == 1 else {})})
        return
    from rich.table import Table

    for fs, result in results.items():
        rows = study_table(result)
        table = Table(title=f"convergence study: {sc.name} ({samples} runs, features {fs})")
        for key in rows[0]:
            table.add_column(str(key))
        for row in rows:
            table.add_row(*(f"{v:.3g}" if isinstance(v, float) else str(v) for v in row.values()))
        stdout.print(table)
    side = Table(title=f"side by side: {sc.name}, {samples} runs, {steps} steps, seed {seed}")
    for col in ("feature set (/ model)", "converged", "lost: degenerate", "out of view", "joint limit", "diverged",
                "local minimum", "unfinished", "start across n_z = 0", "start behind a line",
                "converged (others)"):
        side.add_column(col)
    for fs, result in results.items():
        sm = result.summary()
        lf = sm["lost_fraction"]
        side.add_row(fs, f"{sm['converged_fraction']:.1%}", f"{lf['degenerate']:.1%}", f"{lf['out_of_view']:.1%}",
                     f"{lf['joint_limit']:.1%}", f"{lf['diverged']:.1%}", f"{sm['local_minimum_fraction']:.1%}",
                     f"{sm['unfinished_fraction']:.1%}", f"{sm['starts_across_fraction']:.1%}",
                     f"{sm['starts_behind_line_fraction']:.1%}", f"{sm['converged_elsewhere_fraction']:.1%}")
    stdout.print(side)


@app.command("features")
def features(
    trials: int = typer.Option(20, "--trials", min=1, help="Random lines per case."),
    seed: int = typer.Option(0, "--seed", min=0),
    plot: Path = typer.Option(None, "--plot", help="Write the accuracy plot (PNG) here."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Feature error on rendered images against noise, visible arc and xi: great-circle fit,
    the paper's conic fit and Canny + cv2.fitEllipse, side by side.

    Example: catavs study features --trials 20 --plot reports/features.png
    """
    from catavs.image.evaluate import evaluate, write_evaluation_plot

    with progress_bar("study features", enabled=not as_json) as progress:
        rows = evaluate(trials=trials, seed=seed, progress=progress)
    if plot is not None:
        plot.parent.mkdir(parents=True, exist_ok=True)
        write_evaluation_plot(rows, plot)
    if as_json:
        print_json({"rows": rows})
        return
    from rich.table import Table

    table = Table(title=f"feature RMS error |s - s_true| on rendered images ({trials} lines per case)")
    cols = ("xi", "arc", "noise", "site rms px", "great circle", "conic fit", "Canny+fitEllipse",
            "failed gc/conic/canny")
    for col in cols:
        table.add_column(col)
    for r in rows:
        def f(v):
            return "—" if v is None else f"{v:.3g}"
        table.add_row(f(r["xi"]), f(r["arc_deg"]), f(r["noise_sigma"]), f(r["site_rms_px"]), f(r["great_circle_rms"]),
                      f(r["conic_rms"]), f(r["canny_fitellipse_rms"]),
                      f"{r['great_circle_failed']}/{r['conic_failed']}/{r['canny_fitellipse_failed']}")
    stdout.print(table)
