"""Shared pieces of the calibration commands: intrinsics folders, JSON reports, plots.

Every calibration run leaves a JSON report next to the files it wrote (what went
in, what came out, how well it fits, how long each stage took), as OpenSfM's
actions do; plots use matplotlib's Agg backend so they work headless.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import Intrinsics
from .io import CalibrationError, load_camera_info


def load_intrinsics(
    calib_dir: str | Path, names: Iterable[str]
) -> tuple[dict[str, Intrinsics], dict[str, str]]:
    """``calib_dir/<name>.yaml`` for each camera: ``(found, {name: why not})``.

    A missing or unusable file is not fatal here: the caller places the cameras it
    can and names the others.
    """
    root = Path(calib_dir)
    found: dict[str, Intrinsics] = {}
    missing: dict[str, str] = {}
    for name in names:
        path = root / f"{name}.yaml"
        if not path.is_file():
            missing[name] = f"{name}: no intrinsics file {path}"
            continue
        try:
            found[name] = load_camera_info(path)
        except CalibrationError as exc:
            missing[name] = f"{name}: {exc}"
    return found, missing


def _plain(value: Any) -> Any:
    """JSON-ready copy: arrays to lists, NaN/inf to null (JSON has no NaN)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def write_json(path: str | Path, doc: Mapping[str, Any]) -> None:
    """Write a report as indented JSON (NaN written as null).

    Raises:
        CalibrationError: if the file cannot be written.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(_plain(doc), indent=2) + "\n")
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write: {exc.strerror or exc}") from exc


def pyplot():
    """matplotlib.pyplot on the Agg backend (headless)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str | Path) -> None:
    """Write ``fig`` as PNG and close it. Raises CalibrationError naming the file."""
    fig.tight_layout()
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write: {exc.strerror or exc}") from exc
    finally:
        plt.close(fig)


def plot_rig_and_flight(
    path: str | Path, cameras: Mapping[str, Any], points: np.ndarray, title: str = ""
) -> None:
    """Top (x-y) and front (x-z) views of camera centres, their optical axes and a
    reconstructed flight (as the fisheye anti-UAV paper's Fig. 4b), written as a PNG.

    ``cameras``: name -> :class:`~uav_camera_array.camera.Camera`; ``points`` (P, 3).

    Raises:
        CalibrationError: if the file cannot be written.
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    centres = np.array([c.center for c in cameras.values()]).reshape(-1, 3)
    span = np.ptp(np.vstack([centres, points]) if points.size else centres, axis=0).max()
    arrow = 0.08 * (span if span > 0 else 1.0)
    for ax, (i, j), label in zip(axes, ((0, 1), (0, 2)), ("top view", "front view")):
        if points.size:
            ax.plot(points[:, i], points[:, j], ".", ms=1.5, color="tab:blue", label="flight")
        for name, cam in cameras.items():
            c, z = cam.center, cam.pose.rotation[:, 2]
            ax.plot(c[i], c[j], "^", color="tab:red", ms=8)
            ax.annotate(name, (c[i], c[j]), textcoords="offset points", xytext=(4, 4))
            ax.arrow(c[i], c[j], arrow * z[i], arrow * z[j], color="tab:red", width=0.0,
                     head_width=0.2 * arrow)  # fmt: skip
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)" if j == 1 else "z up (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(label)
        ax.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    _save(plt, fig, path)


def plot_coverage(
    path: str | Path,
    size: tuple[int, int],
    views: Sequence[Any],
    per_view_px: Mapping[str, float],
    title: str = "",
) -> None:
    """Board corners of every accepted view over the image (colour: the view's rms),
    so gaps in the coverage (corners the distortion model was not fitted on) show.

    Raises:
        CalibrationError: if the file cannot be written.
    """
    plt = pyplot()
    w, h = size
    fig, ax = plt.subplots(figsize=(8, 8 * h / w + 0.8))
    vmax = max(per_view_px.values(), default=1.0) or 1.0
    sc = None
    for v in views:
        uv = v.image_points
        sc = ax.scatter(uv[:, 0], uv[:, 1], s=4, c=np.full(len(uv), per_view_px.get(v.name, 0.0)),
                        cmap="viridis", vmin=0.0, vmax=vmax)  # fmt: skip
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(title or f"board coverage: {len(views)} views")
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="view rms reprojection error (px)", shrink=0.8)
    _save(plt, fig, path)
