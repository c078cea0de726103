"""Shared pieces of the calibration commands: intrinsics folders, JSON reports, plots.

Every calibration run leaves a JSON report next to the files it wrote (what went
in, what came out, how well it fits, how long each stage took), as OpenSfM's
actions do; plots use matplotlib's Agg backend so they work headless.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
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
