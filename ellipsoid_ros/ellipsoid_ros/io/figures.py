"""The figures of a run, from plain arrays: the seed's Figures 1–5 and the members' tracks.

Used by ``ellipsoid solve --out`` (a solved trajectory), ``ellipsoid plot`` (a
recording) and the demo, so one drawing serves all three. No rclpy here.

Figures written (2-D runs): ``tube.png`` (the container tube in ``(x, y, t)`` with
each obstacle's tube, seed Figures 1 and 2), ``terminal.png`` (the terminal
ellipse against the target ellipse, with the centre's path and the obstacles,
seed Figures 3 and 4), ``center.png`` (centre against the target over time),
``configuration.png`` (entries of ``Q`` against ``Q_T`` over time, seed Figure 5)
and, with members, ``members.png``. In 3-D, ``tube.png`` shows ellipsoids at
a few instants in ``(x, y, z)`` instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_CONTAINER = "#1f77b4"
_OBSTACLE = "#d62728"
_TARGET = "#2ca02c"


@dataclass(frozen=True)
class ObstacleTrack:
    """An obstacle as it was: centres over time and a fixed configuration.

    Attributes
    ----------
    name : str
    t : ndarray, shape (T,)
    centers : ndarray, shape (T, n)
    configuration : ndarray, shape (n, n)
    """

    name: str
    t: FloatArray
    centers: FloatArray
    configuration: FloatArray


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def ellipse_points(center: FloatArray, Q: FloatArray, count: int = 120) -> FloatArray:
    """Boundary points ``c + Q^{1/2} (cos θ, sin θ)`` of a 2-D ellipse, shape ``(count, 2)``."""
    eigenvalues, vectors = np.linalg.eigh(Q[:2, :2])
    root = (vectors * np.sqrt(np.maximum(eigenvalues, 0.0))) @ vectors.T
    theta = np.linspace(0.0, 2.0 * np.pi, count)
    circle = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return np.asarray(center[:2] + circle @ root.T, dtype=np.float64)


def _ellipsoid_surface(center: FloatArray, Q: FloatArray, count: int = 20) -> tuple[FloatArray, ...]:
    eigenvalues, vectors = np.linalg.eigh(Q)
    root = (vectors * np.sqrt(np.maximum(eigenvalues, 0.0))) @ vectors.T
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, count), np.linspace(0, np.pi, count // 2))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    points = center + sphere @ root.T
    return points[..., 0], points[..., 1], points[..., 2]


def _tube_surface(
    t: FloatArray, centers: FloatArray, Qs: FloatArray, count: int = 48
) -> tuple[FloatArray, ...]:
    rings = np.stack([ellipse_points(c, Q, count) for c, Q in zip(centers, Qs, strict=True)])
    return rings[..., 0], rings[..., 1], np.repeat(t[:, None], count, axis=1)


def _subsample(length: int, most: int) -> NDArray[np.intp]:
    return np.unique(np.linspace(0, length - 1, min(length, most)).round().astype(np.intp))


def write_figures(
    out_dir: str | Path,
    t: FloatArray,
    q: FloatArray,
    Q: FloatArray,
    *,
    target: tuple[FloatArray, FloatArray] | None = None,
    obstacles: Sequence[ObstacleTrack] = (),
    members: tuple[FloatArray, FloatArray] | None = None,
    title: str = "",
) -> list[Path]:
    """Draw the figures of one run into ``out_dir`` and return their paths.

    Parameters
    ----------
    out_dir : folder, created if missing
    t : ndarray, shape (T,)
    q : ndarray, shape (T, n)
        Container centres.
    Q : ndarray, shape (T, n, n)
        Container configuration matrices.
    target : (center (n,), configuration (n, n)), optional
    obstacles : sequence of :class:`ObstacleTrack`
    members : (t (K,), positions (K, N, n)), optional
        Member positions over time.
    title : str
        Put in front of every figure title (e.g. the scenario name).
    """
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    n = q.shape[1]
    prefix = f"{title}: " if title else ""
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        path = out / name
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(path)

    # Seed Figures 1 and 2: the tube, with the obstacles' tubes.
    fig = plt.figure(figsize=(7.5, 6.0))
    ax = fig.add_subplot(projection="3d")
    if n == 2:
        rows = _subsample(len(t), 60)
        X_, Y_, Z_ = _tube_surface(t[rows], q[rows], Q[rows])
        ax.plot_surface(X_, Z_, Y_, color=_CONTAINER, alpha=0.35, linewidth=0, shade=True)
        ax.plot(q[:, 0], t, q[:, 1], color=_CONTAINER, lw=1.5, label="container centre")
        for ob in obstacles:
            ob_rows = _subsample(len(ob.t), 40)
            Qb = np.repeat(ob.configuration[None], len(ob_rows), axis=0)
            X_, Y_, Z_ = _tube_surface(ob.t[ob_rows], ob.centers[ob_rows], Qb)
            ax.plot_surface(X_, Z_, Y_, color=_OBSTACLE, alpha=0.35, linewidth=0, shade=True)
        if target is not None:
            ring = ellipse_points(target[0], target[1])
            ax.plot(ring[:, 0], np.full(len(ring), t[-1]), ring[:, 1], color=_TARGET, lw=2, label="target")
        ax.set_xlabel("x")
        ax.set_ylabel("t [s]")
        ax.set_zlabel("y")
    else:
        for k in _subsample(len(t), 6):
            ax.plot_surface(*_ellipsoid_surface(q[k], Q[k]), color=_CONTAINER, alpha=0.25, linewidth=0)
        ax.plot(q[:, 0], q[:, 1], q[:, 2], color=_CONTAINER, lw=1.5, label="container centre")
        for ob in obstacles:
            for k in _subsample(len(ob.t), 3 if np.ptp(ob.centers, axis=0).max() > 0 else 1):
                ax.plot_surface(
                    *_ellipsoid_surface(ob.centers[k], ob.configuration),
                    color=_OBSTACLE,
                    alpha=0.3,
                    linewidth=0,
                )
        if target is not None:
            ax.plot_wireframe(
                *_ellipsoid_surface(target[0], target[1]), color=_TARGET, lw=0.6, label="target"
            )
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
    ax.legend(loc="upper left")
    ax.set_title(prefix + "container tube and obstacles")
    save(fig, "tube.png")

    # Seed Figures 3 and 4: terminal ellipse against the target, in the plane.
    fig, ax = plt.subplots(figsize=(6.5, 6.0))
    for k in _subsample(len(t), 11):
        ring = ellipse_points(q[k], Q[k])
        ax.plot(ring[:, 0], ring[:, 1], color=_CONTAINER, lw=0.6, alpha=0.5)
    ax.plot(q[:, 0], q[:, 1], color=_CONTAINER, lw=1.2, label="centre path")
    ring = ellipse_points(q[-1], Q[-1])
    ax.plot(ring[:, 0], ring[:, 1], color=_CONTAINER, lw=2.2, label="terminal ellipse")
    if target is not None:
        ring = ellipse_points(target[0], target[1])
        ax.plot(ring[:, 0], ring[:, 1], "--", color=_TARGET, lw=2.0, label="target ellipse")
    for i, ob in enumerate(obstacles):
        for k in _subsample(len(ob.t), 5 if np.ptp(ob.centers, axis=0).max() > 0 else 1):
            ring = ellipse_points(ob.centers[k], ob.configuration)
            ax.fill(
                ring[:, 0], ring[:, 1], color=_OBSTACLE, alpha=0.3, label="obstacle" if i == k == 0 else None
            )
    if members is not None:
        positions = np.asarray(members[1])
        ax.plot(positions[-1, :, 0], positions[-1, :, 1], "k.", ms=5, label="members (end)")
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(prefix + "terminal ellipse and target" + (" (x-y projection)" if n > 2 else ""))
    save(fig, "terminal.png")

    # Centre against the target over time.
    fig, axes = plt.subplots(n, 1, figsize=(6.5, 1.8 * n + 0.6), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(t, q[:, i], color=_CONTAINER, label=f"q_{i + 1}(t)")
        if target is not None:
            ax.axhline(target[0][i], color=_TARGET, ls="--", label=f"target q_{i + 1}")
        ax.set_ylabel(f"q_{i + 1}")
        ax.legend(loc="best", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    np.atleast_1d(axes)[0].set_title(prefix + "centre against the target")
    save(fig, "center.png")

    # Seed Figure 5: the configuration matrix against the target.
    fig, axes = plt.subplots(n, n, figsize=(2.6 * n + 1, 2.0 * n + 0.6), sharex=True, squeeze=False)
    for i in range(n):
        for j in range(n):
            ax = axes[i][j]
            ax.plot(t, Q[:, i, j], color=_CONTAINER)
            if target is not None:
                ax.axhline(target[1][i, j], color=_TARGET, ls="--")
            ax.set_title(f"Q_{i + 1}{j + 1}", fontsize=9)
    for j in range(n):
        axes[-1][j].set_xlabel("t [s]")
    fig.suptitle(prefix + "configuration matrix (solid) against Q_T (dashed)")
    fig.tight_layout()
    save(fig, "configuration.png")

    if members is not None:
        member_t, positions = np.asarray(members[0]), np.asarray(members[1])
        fig, ax = plt.subplots(figsize=(6.5, 6.0))
        for i in range(positions.shape[1]):
            ax.plot(positions[:, i, 0], positions[:, i, 1], lw=0.8)
        for k in _subsample(len(t), 6):
            ring = ellipse_points(q[k], Q[k])
            ax.plot(ring[:, 0], ring[:, 1], color=_CONTAINER, lw=0.6, alpha=0.6)
        for ob in obstacles:
            ring = ellipse_points(ob.centers[-1], ob.configuration)
            ax.fill(ring[:, 0], ring[:, 1], color=_OBSTACLE, alpha=0.3)
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_title(
            prefix + f"members' tracks ({positions.shape[1]} members, {member_t[-1] - member_t[0]:.1f} s)"
        )
        save(fig, "members.png")
    return written
