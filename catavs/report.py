"""Paper-like figures of one run: Figs. 3-5 (arm) and 13-15 (Pioneer) of the paper.

:func:`write_report` takes an :class:`~catavs.runner.arm.ArmRunResult` or a
:class:`~catavs.runner.pioneer.PioneerRunResult` and writes PNGs into a folder: the figures of its
robot (its registry entry's, :mod:`catavs.figures`). matplotlib is imported (and switched to the
Agg backend) only when a report is written.
"""

from __future__ import annotations

from pathlib import Path

from catavs.runner.arm import ArmRunResult
from catavs.runner.pioneer import PioneerRunResult
from catavs.runner.robots import ROBOTS

from .figures import DPI

__all__ = ["write_report"]


def write_report(result: ArmRunResult | PioneerRunResult, out_dir: str | Path) -> list[Path]:
    """Write the figures of one run into ``out_dir`` (created if needed); return the PNG paths.

    Arm: feature_error, velocities, trajectory_3d, image_trajectories, pose_error.
    Pioneer: deviations, path, image_trajectory, commands.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = ROBOTS.get(getattr(getattr(result, "scenario", None), "kind", None))
    if robot is None or not isinstance(result, robot.result_type):
        raise TypeError(f"write_report: expected an arm or Pioneer run result, got {type(result).__name__}")
    figs = robot.figures(result, plt)
    paths = []
    for name, fig in figs:
        path = out / f"{name}.png"
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        paths.append(path)
    return paths
