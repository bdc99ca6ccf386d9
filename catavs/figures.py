"""Paper-like figures of one run, each robot's: Figs. 3-5 (arm, :func:`arm_figures`) and 13-15
(Pioneer, :func:`pioneer_figures`) of the paper, as (name, matplotlib figure). The robot's
registry entry names its function (:mod:`catavs.runner.robots`, ``figures``);
:func:`catavs.report.write_report` saves them as PNGs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from catavs.camera import CentralCamera
from catavs.conics import sample_line_image
from catavs.geometry import pose_inverse
from catavs.lines import PluckerLine
from catavs.pipeline.pioneer import camera_pose_world

DPI = 110
#: Intermediate conics drawn between the initial and final images.
N_INTERMEDIATE = 8
#: Half-length (m) of the segments standing for the lines in 3-D.
SEGMENT_HALF_M = 1.0
_AXES = ("x", "y", "z")

if TYPE_CHECKING:
    from catavs.runner.arm import ArmRunResult
    from catavs.runner.pioneer import PioneerRunResult

__all__ = ["arm_figures", "pioneer_figures"]


# ------------------------------------------------------------------------------------ helpers
def _subsample(n: int, k: int = N_INTERMEDIATE) -> np.ndarray:
    """k indices strictly between 0 and n - 1, evenly spaced (fewer if n is small)."""
    return np.unique(np.linspace(0, n - 1, k + 2).round().astype(int))[1:-1]


def _conic_xy(line_c: PluckerLine, camera: CentralCamera, step_px: float = 4.0) -> np.ndarray:
    """Pixels (M, 2) of a line's image, NaN-separated where the visible image is broken."""
    pts, _ = sample_line_image(line_c, camera, step_px)
    if pts.shape[0] < 2:
        return np.full((1, 2), np.nan)
    gap = np.flatnonzero(np.linalg.norm(np.diff(pts, axis=0), axis=1) > 3.0 * step_px)
    return np.insert(pts, gap + 1, np.nan, axis=0)


def _closest_points_px(lines_o: PluckerLine, T_c_o: np.ndarray, camera: CentralCamera) -> np.ndarray:
    """Image (T, k, 2) of each line's point closest to the camera, for poses T_c_o (T, 4, 4)."""
    R, t = T_c_o[:, None, :3, :3], T_c_o[:, None, :3, 3]
    P = np.einsum("tkij,kj->tki", R, lines_o.closest_point) + t
    u = np.einsum("tkij,kj->tki", R, lines_o.u)
    closest = P - np.sum(P * u, axis=-1, keepdims=True) * u
    return camera.project(closest)[0]


def _image_axes(ax, camera: CentralCamera, title: str) -> None:
    """Image rectangle, pixel axes with v downwards, the mirror's rim if it shows in the image."""
    w, h = camera.width_px, camera.height_px
    ax.plot([0, w, w, 0, 0], [0, 0, h, h, 0], color="0.3", lw=1.0, label="image border")
    if camera.max_view_angle_rad < np.pi - 1e-9:
        a = camera.max_view_angle_rad - 1e-6
        phi = np.linspace(0.0, 2.0 * np.pi, 361)
        rim = np.stack([np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi), np.full_like(phi, np.cos(a))], -1)
        uv = camera.project(rim)[0]
        if camera.in_image(uv).any():
            ax.plot(uv[:, 0], uv[:, 1], color="0.5", ls=":", lw=1.0, label="mirror rim")
    pad = 0.04 * max(w, h)
    ax.set_xlim(-pad, w + pad)
    ax.set_ylim(h + pad, -pad)  # image convention: v grows downwards
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(title)


def _triad(ax, T: np.ndarray, length: float, label: str, style: str) -> None:
    """Small RGB axis triad of pose T (4, 4) in a 3-D axes, with a labelled origin."""
    o = T[:3, 3]
    for i, c in enumerate("rgb"):
        e = o + length * T[:3, i]
        ax.plot([o[0], e[0]], [o[1], e[1]], [o[2], e[2]], color=c, ls=style, lw=1.5)
    ax.scatter(*o, color="k", s=12)
    ax.text(*o, f" {label}", fontsize=8)


def _set_equal_3d(ax, pts: np.ndarray) -> None:
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    c, r = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 0.1)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)


# ------------------------------------------------------------------------------------ arm
def _shade_steps(ax, it: np.ndarray, marked: np.ndarray, label: str) -> None:
    """Shade the runs of consecutive marked steps (bool (N,)) on ``ax``, one legend entry."""
    if not np.any(marked):
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], marked.astype(int), [0]])))
    for k, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(it[a] - 0.5, it[b - 1] + 0.5, color="orange", alpha=0.25, lw=0, label=label if k == 0 else None)


def arm_figures(r: ArmRunResult, plt) -> list:
    """The arm's: feature_error, velocities, trajectory_3d, image_trajectories, pose_error."""
    eye_in_hand = r.scenario.configuration == "eye-in-hand"
    tag = f"{r.scenario.name} ({r.feature_mode} features)"
    it = np.arange(1, r.t_s.size + 1)
    figs = []

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    err = r.s - r.s_star
    for j in range(err.shape[1]):
        a1.plot(it, err[:, j], lw=1.2, label=f"line {j // 2 + 1}, B{3 + j % 2}")
    a1.axhline(0.0, color="k", lw=0.5)
    a1.set_ylabel("s - s* (dimensionless)")
    a1.set_title(f"Feature error (Fig. 5c) - {tag}")
    a1.legend(ncol=4, fontsize=7)
    a2.semilogy(it, np.maximum(r.error_norm, 1e-16), color="k")
    a2.set_ylabel("|s - s*|")
    a2.set_xlabel("iteration")
    a2.grid(True, which="both", alpha=0.3)
    figs.append(("feature_error", fig))

    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for ax, sl, unit, sym in ((axes[0], slice(0, 3), "m/s", "v"), (axes[1], slice(3, 6), "rad/s", "w")):
        for i, c in enumerate("rgb"):
            ax.plot(it, r.twist_applied[:, sl][:, i], color=c, label=f"{sym}{_AXES[i]}")
            ax.plot(it, r.twist_commanded[:, sl][:, i], color=c, lw=0.8, ls="--", alpha=0.6)
        ax.plot([], [], "k--", lw=0.8, alpha=0.6, label="commanded")
        _shade_steps(ax, it, r.twist_mismatch, "applied twist off the command by > 5 %")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{'translational' if sym == 'v' else 'rotational'} velocity ({unit})")
        ax.legend(fontsize=8)
    marked = int(np.count_nonzero(r.twist_mismatch))
    axes[0].set_title(f"Camera velocities (Fig. 5a, b): applied solid, commanded dashed\n{tag}"
                      f"{f'; {marked} steps off the command (shaded)' if marked else ''}")
    axes[1].set_xlabel("iteration")
    figs.append(("velocities", fig))

    figs.append(("trajectory_3d", _arm_trajectory(r, plt, eye_in_hand, tag)))
    figs.append(("image_trajectories", _arm_image(r, plt, tag)))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    i0 = np.arange(r.translation_error_m.size)
    for ax, e, c, unit in ((a1, r.translation_error_m, "tab:blue", "translation error (m)"),
                           (a2, r.rotation_error_deg, "tab:red", "rotation error (deg)")):
        ax.semilogy(i0, np.maximum(e, 1e-16), color=c)
        ax.set_ylabel(unit)
        ax.grid(True, which="both", alpha=0.3)
    a1.set_title(f"{'Camera' if eye_in_hand else 'Target'} pose error - {tag}")
    a2.set_xlabel("iteration")
    figs.append(("pose_error", fig))
    return figs


def _arm_trajectory(r: ArmRunResult, plt, eye_in_hand: bool, tag: str):
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    T_moving = r.T_world_camera if eye_in_hand else r.T_world_target
    T_star = r.T_world_camera_desired if eye_in_hand else r.T_world_target_desired
    p = T_moving[:, :3, 3]
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="k", lw=1.5,
            label=f"{'camera' if eye_in_hand else 'target'} trajectory")
    poses = [(T_moving[0], "initial", "--"), (T_star, "desired", "-")]
    if not eye_in_hand:
        poses.append((r.T_world_camera[0], "camera", "-"))
    pts = [p]
    t_seg = np.array([-SEGMENT_HALF_M, SEGMENT_HALF_M])
    sets = [(r.T_world_target[0], "-", "")] if eye_in_hand else [
        (T_star, "-", " (desired)"), (r.T_world_target[0], "--", " (initial)")]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for s_i, (T_w_o, style, label) in enumerate(sets):
        seg = r.lines_target.transformed(T_w_o).points(t_seg)  # (k, 2, 3)
        for j in range(seg.shape[0]):
            ax.plot(seg[j, :, 0], seg[j, :, 1], seg[j, :, 2], color=colors[j % len(colors)],
                    ls=style, lw=2.0, label=f"line {j + 1}{label}" if s_i == 0 else None)
        pts.append(seg.reshape(-1, 3))
    if not eye_in_hand:
        ax.plot([], [], "k--", label="lines at the initial target pose")
    allp = np.concatenate(pts)
    size = 0.08 * float(np.max(np.ptp(allp, axis=0)))
    for T, label, style in poses:
        _triad(ax, T, size, label, style)
        pts.append(T[None, :3, 3])
    _set_equal_3d(ax, np.concatenate(pts))
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_zlabel("Z (m)")
    ax.set_title(f"Lines and {'camera' if eye_in_hand else 'target'} trajectory in 3-D (Fig. 3)\n{tag}")
    ax.legend(fontsize=8, loc="upper left")
    return fig


def _arm_image(r: ArmRunResult, plt, tag: str):
    camera = r.scenario.camera.build()
    T_c_o = pose_inverse(r.T_world_camera) @ r.T_world_target  # (N + 1, 4, 4)
    n = T_c_o.shape[0]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, ax = plt.subplots(figsize=(11, 7))
    k = len(r.lines_target)
    for i in _subsample(n):
        lc = r.lines_target.transformed(T_c_o[i])
        for j in range(k):
            xy = _conic_xy(lc[j], camera)
            ax.plot(xy[:, 0], xy[:, 1], color=colors[j % len(colors)], lw=0.6, alpha=0.35)
    for idx, style, name in ((0, "--", "initial"), (n - 1, "-", "final")):
        lc = r.lines_target.transformed(T_c_o[idx])
        for j in range(k):
            xy = _conic_xy(lc[j], camera)
            ax.plot(xy[:, 0], xy[:, 1], color=colors[j % len(colors)], ls=style, lw=1.8,
                    label=f"line {j + 1} {name}")
    track = _closest_points_px(r.lines_target, T_c_o, camera)
    for j in range(k):
        ax.plot(track[:, j, 0], track[:, j, 1], color=colors[j % len(colors)], ls=":", lw=1.2)
        ax.plot(*track[0, j], "o", mfc="none", color=colors[j % len(colors)])
        ax.plot(*track[-1, j], "o", color=colors[j % len(colors)])
    ax.plot([], [], "k:", label="closest-point track (o start, • end)")
    _image_axes(ax, camera, f"Conics in the image plane (Fig. 4) - {tag}")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------ Pioneer
def pioneer_figures(r: PioneerRunResult, plt) -> list:
    """The Pioneer's: deviations, path, image_trajectory, commands."""
    tag = f"{r.scenario.name} ({r.feature_mode} features)"
    d = r.distance_x_m
    figs = []

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.plot(d, r.lateral_error_m, color="tab:blue", label="y - y*")
    a1.axhline(r.predicted_steady_state_error_m, color="k", ls="--", lw=1.0,
               label=f"predicted steady state ({r.predicted_steady_state_error_m:+.3f} m)")
    a1.set_ylabel("lateral deviation y - y* (m)")
    a1.set_title(f"Lateral and angular deviations (Figs. 13, 15) - {tag}")
    a1.legend(fontsize=8)
    a2.plot(d, r.state[:, 2], color="tab:red", label="theta")
    a2.axhline(0.0, color="k", ls="--", lw=1.0, label="predicted steady state (0 rad)")
    a2.set_ylabel("angular deviation theta (rad)")
    a2.set_xlabel("distance travelled along the line (m)")
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(True, alpha=0.3)
    figs.append(("deviations", fig))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    x, y = r.state[:, 0], r.state[:, 1]
    ax.axhline(0.0, color="k", lw=2.0, label=f"line (y = 0, {r.scenario.line_height_m:g} m above)")
    ax.axhline(r.y_star, color="k", ls="--", lw=1.0, label=f"y* = {r.y_star:g} m")
    ax.plot(x, y, color="tab:blue", label="robot path")
    q = np.unique(np.linspace(0, x.size - 1, 15).round().astype(int))
    ax.quiver(x[q], y[q], np.cos(r.state[q, 2]), np.sin(r.state[q, 2]), color="tab:blue",
              scale=30, width=0.003)
    ax.plot(x[0], y[0], "o", color="tab:green", label="start")
    ax.set_xlabel("world X (m)")
    ax.set_ylabel("world Y (m)")
    ax.set_ylim(min(-0.2, float(y.min()) - 0.2), max(float(y.max()), r.y_star) + 0.3)
    ax.set_title(f"Robot path in the world plane - {tag}")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(True, alpha=0.3)
    figs.append(("path", fig))

    figs.append(("image_trajectory", _pioneer_image(r, plt, tag)))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ds = d[: r.omega_cmd.size]
    for ax, cmd, app, name, unit in ((a1, r.omega_cmd, r.omega_applied, "omega", "angular velocity (rad/s)"),
                                     (a2, r.v_cmd, r.v_applied, "v", "linear velocity (m/s)")):
        ax.plot(ds, cmd, color="tab:orange", lw=1.0, label=f"{name} commanded")
        ax.plot(ds, app, color="tab:blue", lw=1.0, ls="--", label=f"{name} applied")
        ax.set_ylabel(unit)
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    a1.set_title(f"Commands ({int(np.count_nonzero(r.wheel_limited))} wheel-limited steps) - {tag}")
    a2.set_ylim(0.0, 1.25 * max(float(np.max(np.abs(r.v_cmd), initial=0.0)), 1e-3))
    a2.set_xlabel("distance travelled along the line (m)")
    figs.append(("commands", fig))
    return figs


def _pioneer_image(r: PioneerRunResult, plt, tag: str):
    camera = r.scenario.camera.build()
    h = r.scenario.line_height_m
    line_w = PluckerLine.from_point_direction(np.array([0.0, 0.0, h]), np.array([1.0, 0.0, 0.0]))
    T_c_w = pose_inverse(np.array([camera_pose_world(s) for s in r.state]))
    n = T_c_w.shape[0]
    fig, ax = plt.subplots(figsize=(8, 6.5))
    for i in _subsample(n):
        xy = _conic_xy(line_w.transformed(T_c_w[i]), camera)
        ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", lw=0.6, alpha=0.35)
    desired = pose_inverse(camera_pose_world(np.array([0.0, r.y_star, 0.0])))
    for T, style, color, label in ((T_c_w[0], "--", "tab:red", "initial"),
                                   (T_c_w[-1], "-", "tab:blue", "final"),
                                   (desired, ":", "k", "desired (y*, theta = 0)")):
        xy = _conic_xy(line_w.transformed(T), camera)
        ax.plot(xy[:, 0], xy[:, 1], color=color, ls=style, lw=1.8, label=label)
    one = PluckerLine(line_w.n[None], line_w.u[None], line_w.h[None])
    track = _closest_points_px(one, T_c_w, camera)[:, 0]
    ax.plot(track[:, 0], track[:, 1], color="tab:green", lw=1.2, label="closest-point track")
    ax.plot(*track[0], "o", mfc="none", color="tab:green")
    _image_axes(ax, camera, f"Line image trajectory (Fig. 14) - {tag}")
    ax.legend(fontsize=8, loc="lower right")
    return fig
