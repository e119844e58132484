"""Headless rendering of a recorded rollout: an animated GIF of the robot as a stick figure, and its gait diagram
(matplotlib)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import imageio.v2 as imageio  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hexnewton.sim.geometry import rotate_vectors  # noqa: E402


def leg_polylines(poses: np.ndarray, segment_body: np.ndarray, foot_offset: np.ndarray) -> np.ndarray:
    """(legs, 4, 3) points coxa joint -> femur joint -> tibia joint -> foot for one pose set (bodies, 7)."""
    lines = []
    for leg in range(segment_body.shape[0]):
        pts = [poses[segment_body[leg, s], :3] for s in range(3)]
        tibia = poses[segment_body[leg, 2]]
        pts.append(tibia[:3] + rotate_vectors(tibia[3:7], foot_offset))
        lines.append(pts)
    return np.array(lines)


def body_outline(pose: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    hx, hy, _ = half_extents
    corners = np.array([[hx, hy, 0], [hx, -hy, 0], [-hx, -hy, 0], [-hx, hy, 0], [hx, hy, 0]], dtype=float)
    return pose[:3] + rotate_vectors(np.broadcast_to(pose[3:7], (5, 4)), corners)


def render_gif(
    path: str | Path,
    body_poses: np.ndarray,
    segment_body: np.ndarray,
    foot_offset: np.ndarray,
    half_extents: np.ndarray,
    control_dt: float,
    *,
    foot_contacts: np.ndarray | None = None,
    terrain_height=None,
    every: int = 2,
    max_frames: int = 150,
    title: str = "",
) -> int:
    """Write an animated GIF of one env's rollout; ``body_poses`` is (steps, bodies, 7). Returns frames."""
    frames = []
    steps = list(range(0, body_poses.shape[0], every))[:max_frames]
    fig = plt.figure(figsize=(5, 4), dpi=80)
    for t in steps:
        fig.clf()
        ax = fig.add_subplot(projection="3d")
        poses = body_poses[t]
        centre = poses[0, :3]
        if terrain_height is not None:
            gx, gy = np.meshgrid(
                np.linspace(centre[0] - 0.5, centre[0] + 0.5, 11), np.linspace(centre[1] - 0.5, centre[1] + 0.5, 11)
            )
            ax.plot_wireframe(gx, gy, terrain_height(gx, gy), color="0.75", linewidth=0.5)
        outline = body_outline(poses[0], half_extents)
        ax.plot(outline[:, 0], outline[:, 1], outline[:, 2], color="tab:blue", linewidth=2)
        for leg, line in enumerate(leg_polylines(poses, segment_body, foot_offset)):
            touching = foot_contacts is not None and foot_contacts[t, leg] > 0.5
            ax.plot(
                line[:, 0],
                line[:, 1],
                line[:, 2],
                color="tab:red" if touching else "tab:orange",
                linewidth=2,
                marker="o",
                markersize=2,
            )
        ax.set_xlim(centre[0] - 0.35, centre[0] + 0.35)
        ax.set_ylim(centre[1] - 0.35, centre[1] + 0.35)
        ax.set_zlim(centre[2] - 0.25, centre[2] + 0.2)
        ax.set_box_aspect((1, 1, 0.64))
        ax.view_init(elev=20, azim=-60)
        ax.set_title(f"{title}  t = {t * control_dt:5.2f} s  x = {centre[0]:+.2f} m", fontsize=8)
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.set_zticklabels([])
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    imageio.mimsave(path, frames, duration=1000.0 * every * control_dt, loop=0)  # [ms] per frame: real time
    return len(frames)


def plot_gait(
    foot_contacts: np.ndarray, control_dt: float, leg_names: list[str], out: str | Path, *, title: str = ""
) -> None:
    """The gait diagram of one robot: a row per leg in ``leg_names``' order (top to bottom), dark where that foot
    touches the ground; ``foot_contacts`` is (steps, legs) of booleans, one row per control step of ``control_dt``
    [s]. The duty factor (fraction of time in contact) is written beside each row."""
    contacts = np.asarray(foot_contacts, dtype=bool)
    steps, legs = contacts.shape
    fig, ax = plt.subplots(figsize=(8, 0.35 * legs + 1.2), dpi=120)
    ax.imshow(
        ~contacts.T,
        aspect="auto",
        cmap="gray",
        vmin=0,
        vmax=1,
        interpolation="nearest",
        extent=(0.0, steps * control_dt, legs - 0.5, -0.5),
    )
    ax.set_yticks(range(legs), leg_names)
    for leg in range(legs):
        ax.annotate(
            f"{contacts[:, leg].mean():.0%}",
            (1.0, leg),
            xycoords=("axes fraction", "data"),
            xytext=(4, 0),
            textcoords="offset points",
            va="center",
            fontsize=8,
        )
    ax.set_xlabel("time [s]")
    ax.set_title(title or "gait: foot contacts (dark) per leg; duty factor on the right", fontsize=10)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
