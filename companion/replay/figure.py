"""The flight experiment's Figure 10 from a replay: four panels in one PNG.

Upper left: a raw frame with the detection marked. Upper right: the particle density before the
target was first detected (the searched footprints have emptied, particles have moved along the
roads). Lower left: right after the first detection (a few particles near it carry the weight).
Lower right: after many detections (the cloud has collapsed around the target).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from camera.geometry import CameraModel, Pose
from companion.tracking.particles import ParticleSet
from infotrack.roads import RoadNetwork


@dataclass(frozen=True)
class DensitySnapshot:
    """The particle set at one frame, with the pose then and how many track points precede it."""

    title: str
    time_s: float
    particles: ParticleSet
    pose: Pose
    track_len: int  # the UAV track up to this frame is track_ne[:track_len]
    detections: int


def snapshot(
    title: str, time_s: float, ps: ParticleSet, pose: Pose, track_len: int, detections: int
) -> DensitySnapshot:
    """A copy (the filter replaces its set; the copy keeps this moment)."""
    return DensitySnapshot(
        title,
        float(time_s),
        ParticleSet(ps.positions.copy(), ps.log_weights.copy()),
        pose,
        int(track_len),
        int(detections),
    )


def _density(
    ax, snap: DensitySnapshot, track_ne: np.ndarray, roads: RoadNetwork, camera: CameraModel
) -> None:
    for road in roads.roads:
        pts = np.vstack([road.points, road.points[:1]]) if road.closed else road.points
        ax.plot(pts[:, 1], pts[:, 0], color="0.75", lw=3, zorder=0)
    w = snap.particles.weights()
    order = np.argsort(w)  # heaviest drawn last
    pos = snap.particles.positions[order]
    ax.scatter(pos[:, 1], pos[:, 0], s=4, c=w[order], cmap="viridis", zorder=2)
    track = track_ne[: snap.track_len]
    if len(track):
        ax.plot(track[:, 1], track[:, 0], "b-", lw=0.8, zorder=1)
    fp = camera.footprint(snap.pose)
    if not fp.empty:
        poly = np.vstack([fp.polygon, fp.polygon[:1]])
        ax.plot(poly[:, 1], poly[:, 0], "r-", lw=1, zorder=3)
    ax.plot(snap.pose.position_ned[1], snap.pose.position_ned[0], "b^", ms=7, zorder=4)
    mean = w @ snap.particles.positions
    ax.set_title(
        f"{snap.title}\nt = {snap.time_s:.1f} s, {snap.detections} detection(s), "
        f"mean ({mean[0]:.0f}, {mean[1]:.0f}) m",
        fontsize=9,
    )
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")


def plot_figure10(
    path: Path,
    raw_rgb: np.ndarray | None,
    raw_title: str,
    panels: list[DensitySnapshot | None],
    track_ne: np.ndarray,
    roads: RoadNetwork,
    camera: CameraModel,
) -> None:
    """Write the 2 x 2 figure (``track_ne`` (M, 2): the UAV's north/east at every processed
    frame); a missing panel (e.g. never detected) is drawn as a note."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 10))
    ax = axes[0, 0]
    if raw_rgb is not None:
        ax.imshow(raw_rgb)
        ax.set_title(raw_title, fontsize=9)
    else:
        ax.text(0.5, 0.5, "no detection in the replay", ha="center", va="center")
    ax.set_axis_off()
    for ax, snap in zip((axes[0, 1], axes[1, 0], axes[1, 1]), panels, strict=True):
        if snap is None:
            ax.text(0.5, 0.5, "not reached in this replay", ha="center", va="center")
            ax.set_axis_off()
        else:
            _density(ax, snap, np.asarray(track_ne, float).reshape(-1, 2), roads, camera)
    fig.suptitle("Flight experiment replay (cf. Figure 10)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
