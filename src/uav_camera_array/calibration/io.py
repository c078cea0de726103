"""Calibration files (CONTRACTS.md): ``calib/<camera>.yaml`` and ``calib/extrinsics.yaml``.

``<camera>.yaml`` is the ROS camera_info YAML that ``camera_calibration``
(``cameracalibrator``) writes and ``camera_calibration_parsers`` reads::

    image_width: 2048
    image_height: 2048
    camera_name: cam0
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob        # | rational_polynomial | equidistant
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [...]}
    projection_matrix: {rows: 3, cols: 4, data: [...]}

As in ``camera_calibration_parsers``, a file without ``distortion_model`` is
``plumb_bob``; ``fisheye`` (what older ``cameracalibrator`` releases wrote for
the fisheye model) is read as ``equidistant``. Rectification and projection
matrices are checked when present but not needed: a monocular camera is fully
described by K and D.

``extrinsics.yaml`` says where each camera is, tf convention (position of the
optical centre and orientation ``[qx, qy, qz, qw]`` of ``<camera>_optical`` in
``frame_id``, normally ``map``). Its order is the rig's camera order.

Every unusable input raises :class:`CalibrationError` with one line naming the
file and the field.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..camera import MODELS, N_COEFFS, Camera, CameraError, Intrinsics, Pose
from ..config import load_yaml, yaml_problem
from ..errors import UserError

log = logging.getLogger(__name__)

EXTRINSICS_FILE = "extrinsics.yaml"
# A quaternion whose length is off by more than this is a typo or a wrong field
# order, not rounding; one within it is normalised.
QUATERNION_NORM_TOL = 1e-3
_MODEL_ALIASES = {"fisheye": "equidistant"}


class CalibrationError(UserError, ValueError):
    """A calibration file or folder is unusable; the message names the file and field."""


# ----------------------------------------------------------------- YAML helpers


def _read_yaml(path: Path) -> Any:
    try:
        text = path.read_text()
    except FileNotFoundError as exc:
        raise CalibrationError(f"{path}: no such file") from exc
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    try:
        return load_yaml(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{path}: not valid YAML{yaml_problem(exc)}") from exc


def _float_text(x: float) -> str:
    """Shortest text that reads back as exactly ``x`` under YAML 1.1 and yaml-cpp.

    YAML 1.1 (PyYAML) needs a dot in a float with an exponent: ``1e-05`` would be
    read as a string, ``1.0e-05`` is a float.
    """
    text = repr(float(x))
    if "e" in text and "." not in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or value is None:
        raise CalibrationError(f"{where}: expected a number, got {value!r}")
    if isinstance(value, str):
        # yaml-cpp reads "1e-05" as a number where YAML 1.1 makes it a string.
        try:
            value = float(value)
        except ValueError:
            raise CalibrationError(f"{where}: expected a number, got {value!r}") from None
    if not isinstance(value, int | float):
        raise CalibrationError(f"{where}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise CalibrationError(f"{where}: non-finite number {value}")
    return value


def _numbers(value: Any, n: int | None, where: str) -> np.ndarray:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise CalibrationError(f"{where}: expected a list of numbers, got {value!r}")
    if n is not None and len(value) != n:
        raise CalibrationError(f"{where}: expected {n} numbers, got {len(value)}")
    return np.array([_number(v, f"{where}[{i}]") for i, v in enumerate(value)], dtype=np.float64)


def _integer(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise CalibrationError(f"{where}: expected an integer, got {value!r}")
    return int(value)


def _matrix(doc: Mapping, key: str, shape: tuple[int, int] | None, where: str) -> np.ndarray:
    """A ``{rows, cols, data}`` matrix; ``shape`` None accepts any rows x cols."""
    node = doc.get(key)
    if not isinstance(node, Mapping):
        raise CalibrationError(f"{where}: {key}: expected a mapping with rows, cols and data")
    for field in ("rows", "cols", "data"):
        if field not in node:
            raise CalibrationError(f"{where}: {key}.{field}: missing")
    rows = _integer(node["rows"], f"{where}: {key}.rows")
    cols = _integer(node["cols"], f"{where}: {key}.cols")
    if shape is not None and (rows, cols) != shape:
        raise CalibrationError(f"{where}: {key}: expected {shape[0]}x{shape[1]}, got {rows}x{cols}")
    if rows < 0 or cols < 0:
        raise CalibrationError(f"{where}: {key}: negative size {rows}x{cols}")
    data = _numbers(node["data"], rows * cols, f"{where}: {key}.data")
    return data.reshape(rows, cols)


def _require(doc: Mapping, key: str, where: str) -> Any:
    if key not in doc:
        raise CalibrationError(f"{where}: {key}: missing")
    return doc[key]


# ------------------------------------------------------------------ camera_info


def parse_camera_info(doc: Any, source: str = "camera_info") -> Intrinsics:
    """Intrinsics from a parsed camera_info YAML document; ``source`` names it in errors.

    Raises:
        CalibrationError: missing keys, wrong matrix sizes (rows x cols against the
            data length, or not 3x3 / 3x4), non-finite numbers, an unknown
            distortion model or the wrong number of coefficients for it.
    """
    if not isinstance(doc, Mapping):
        raise CalibrationError(
            f"{source}: expected a camera_info mapping (image_width, camera_matrix, ...)"
        )
    width = _integer(_require(doc, "image_width", source), f"{source}: image_width")
    height = _integer(_require(doc, "image_height", source), f"{source}: image_height")
    if width <= 0 or height <= 0:
        raise CalibrationError(
            f"{source}: image_width/image_height: must be positive, got {width}x{height}"
        )
    name = doc.get("camera_name", "")
    if not isinstance(name, str):
        name = str(name)
    _require(doc, "camera_matrix", source)
    K = _matrix(doc, "camera_matrix", (3, 3), source)
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise CalibrationError(
            f"{source}: camera_matrix.data: expected [fx, s, cx, 0, fy, cy, 0, 0, 1], got {K.ravel().tolist()}"
        )
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise CalibrationError(f"{source}: camera_matrix.data: focal lengths must be positive")
    if "distortion_model" in doc:
        model = doc["distortion_model"]
        if not isinstance(model, str):
            raise CalibrationError(f"{source}: distortion_model: expected a string, got {model!r}")
        model = _MODEL_ALIASES.get(model, model)
    else:
        # camera_calibration_parsers' rule for files older than the field
        log.warning("%s: no distortion_model, assuming plumb_bob", source)
        model = "plumb_bob"
    if model not in MODELS:
        raise CalibrationError(
            f"{source}: distortion_model: unknown model {doc['distortion_model']!r} (known: {', '.join(MODELS)})"
        )
    _require(doc, "distortion_coefficients", source)
    D = _matrix(doc, "distortion_coefficients", None, source)
    if min(D.shape) > 1 and D.size:
        raise CalibrationError(
            f"{source}: distortion_coefficients: expected 1 row, got {D.shape[0]}x{D.shape[1]}"
        )
    D = D.ravel()
    if D.size != N_COEFFS[model]:
        raise CalibrationError(
            f"{source}: distortion_coefficients.data: model {model} takes {N_COEFFS[model]} coefficients, got {D.size}"
        )
    if "rectification_matrix" in doc:
        _matrix(doc, "rectification_matrix", (3, 3), source)
    if "projection_matrix" in doc:
        _matrix(doc, "projection_matrix", (3, 4), source)
    try:
        return Intrinsics(width, height, K, model, D, name)
    except CameraError as exc:
        raise CalibrationError(f"{source}: {exc}") from exc


def camera_info_document(intr: Intrinsics) -> dict[str, Any]:
    """The camera_info YAML mapping of ``intr`` (identity rectification, P = [K | 0])."""
    P = np.hstack([intr.K, np.zeros((3, 1))])
    return {
        "image_width": intr.width,
        "image_height": intr.height,
        "camera_name": intr.name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": intr.K.ravel().tolist()},
        "distortion_model": intr.model,
        "distortion_coefficients": {"rows": 1, "cols": int(intr.D.size), "data": intr.D.tolist()},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).ravel().tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": P.ravel().tolist()},
    }


def load_camera_info(path: str | Path) -> Intrinsics:
    """Read ``calib/<camera>.yaml`` (ROS camera_info YAML).

    ``Intrinsics.name`` is the file's ``camera_name`` (the file stem if absent).

    Raises:
        CalibrationError: unreadable file, bad YAML, or any field
            :func:`parse_camera_info` rejects; the message names the file and field.
    """
    path = Path(path)
    doc = _read_yaml(path)
    if isinstance(doc, Mapping) and not doc.get("camera_name"):
        doc = {**doc, "camera_name": path.stem}
    return parse_camera_info(doc, str(path))


def save_camera_info(path: str | Path, intr: Intrinsics) -> None:
    """Write ``intr`` as a camera_info YAML in ``camera_calibration``'s layout and key order.

    Numbers are written so that they read back bit-exactly. Rectification is the
    identity and the projection matrix ``[K | 0]`` (a monocular camera).

    Raises:
        CalibrationError: if the file cannot be written.
    """
    doc = camera_info_document(intr)
    lines = []
    for key, value in doc.items():
        if isinstance(value, dict):
            lines.append(f"{key}:")
            lines.append(f"  rows: {value['rows']}")
            lines.append(f"  cols: {value['cols']}")
            lines.append(f"  data: [{', '.join(_float_text(x) for x in value['data'])}]")
        elif isinstance(value, str):
            lines.append(yaml.safe_dump({key: value}, default_flow_style=False).rstrip("\n"))
        else:
            lines.append(f"{key}: {value}")
    _write(Path(path), "\n".join(lines) + "\n")


def _write(path: Path, text: str) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write: {exc.strerror or exc}") from exc


# ------------------------------------------------------------------- extrinsics


def parse_extrinsics(doc: Any, source: str = "extrinsics") -> tuple[str, dict[str, Pose]]:
    """``(frame_id, {camera: Pose})`` from a parsed extrinsics document, in file order.

    Raises:
        CalibrationError: missing ``cameras``/``position``/``orientation``, wrong
            lengths, non-finite numbers, or a quaternion whose length is off unity
            by more than 1e-3 (one within that is normalised).
    """
    if not isinstance(doc, Mapping):
        raise CalibrationError(f"{source}: expected a mapping with frame_id and cameras")
    frame_id = doc.get("frame_id", "map")
    if not isinstance(frame_id, str) or not frame_id:
        raise CalibrationError(f"{source}: frame_id: expected a frame name, got {frame_id!r}")
    cameras = _require(doc, "cameras", source)
    if not isinstance(cameras, Mapping) or not cameras:
        raise CalibrationError(f"{source}: cameras: expected a mapping of camera names to poses")
    poses: dict[str, Pose] = {}
    for name, entry in cameras.items():
        where = f"{source}: cameras.{name}"
        if not isinstance(name, str) or not name:
            raise CalibrationError(f"{source}: cameras: camera names must be strings, got {name!r}")
        if not isinstance(entry, Mapping):
            raise CalibrationError(f"{where}: expected a mapping with position and orientation")
        position = _numbers(_require(entry, "position", where), 3, f"{where}.position")
        q = _numbers(_require(entry, "orientation", where), 4, f"{where}.orientation")
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > QUATERNION_NORM_TOL:
            raise CalibrationError(
                f"{where}.orientation: quaternion [qx, qy, qz, qw] has length {norm:.6g}, expected 1"
            )
        poses[name] = Pose.from_quaternion(position, q)
    return frame_id, poses


def extrinsics_document(poses: Mapping[str, Pose], frame_id: str = "map") -> dict[str, Any]:
    """The extrinsics YAML mapping of ``poses``."""
    return {
        "frame_id": frame_id,
        "cameras": {
            name: {"position": pose.position.tolist(), "orientation": pose.quaternion().tolist()}
            for name, pose in poses.items()
        },
    }


def load_extrinsics(path: str | Path) -> tuple[str, dict[str, Pose]]:
    """Read ``calib/extrinsics.yaml``: ``(frame_id, {camera: Pose})`` ordered as in the file.

    Raises:
        CalibrationError: unreadable file, bad YAML (including a camera listed
            twice), or any field :func:`parse_extrinsics` rejects.
    """
    path = Path(path)
    return parse_extrinsics(_read_yaml(path), str(path))


def save_extrinsics(path: str | Path, poses: Mapping[str, Pose], frame_id: str = "map") -> None:
    """Write ``poses`` as ``extrinsics.yaml`` (position, then orientation ``[qx, qy, qz, qw]``).

    The stored quaternion is :meth:`Pose.quaternion`: for poses that were read from
    a file, the file's (normalised) quaternion, so a read-write-read cycle is exact.

    Raises:
        CalibrationError: if the file cannot be written.
    """
    lines = [f"frame_id: {yaml.safe_dump(frame_id).splitlines()[0]}", "cameras:"]
    for name, pose in poses.items():
        lines.append(f"  {yaml.safe_dump(name).splitlines()[0]}:")
        lines.append(f"    position: [{', '.join(_float_text(x) for x in pose.position)}]")
        lines.append(f"    orientation: [{', '.join(_float_text(x) for x in pose.quaternion())}]")
    _write(Path(path), "\n".join(lines) + "\n")


# ------------------------------------------------------------------------- rig


class Rig:
    """The calibrated cameras of the array, in ``extrinsics.yaml`` order.

    ``rig.names``, ``rig.cameras``, ``rig[name]`` (or ``rig[index]``),
    ``rig.index(name)``, ``len(rig)``, iteration over cameras. ``frame_id`` is the
    world frame of the poses; ``source`` the folder it came from (for messages).

    Raises:
        CalibrationError: on an empty rig or duplicate camera names.
    """

    def __init__(self, cameras: Sequence[Camera], frame_id: str = "map", source: str = "") -> None:
        cams = tuple(cameras)
        where = source or "rig"
        if not cams:
            raise CalibrationError(f"{where}: no cameras")
        names = tuple(c.name for c in cams)
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise CalibrationError(f"{where}: camera {dup[0]!r} appears more than once")
        self._cameras = cams
        self._names = names
        self._index = {n: i for i, n in enumerate(names)}
        self.frame_id = frame_id
        self.source = source

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    @property
    def cameras(self) -> tuple[Camera, ...]:
        return self._cameras

    def __len__(self) -> int:
        return len(self._cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self._cameras)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __getitem__(self, key: str | int) -> Camera:
        if isinstance(key, int | np.integer):
            return self._cameras[int(key)]
        return self._cameras[self.index(key)]

    def __repr__(self) -> str:
        return f"Rig({', '.join(self._names)}; frame {self.frame_id})"

    def index(self, name: str) -> int:
        """Position of camera ``name`` (the camera index of ``/uav/observations``).

        Raises:
            CalibrationError: if the rig has no such camera.
        """
        try:
            return self._index[name]
        except KeyError:
            raise CalibrationError(
                f"{self.source or 'rig'}: no camera {name!r} (calibrated: {', '.join(self._names)})"
            ) from None

    def select(self, names: Sequence[str]) -> Rig:
        """The rig restricted to (and ordered as) ``names``, e.g. a configured camera list.

        Raises:
            CalibrationError: if a name is not calibrated.
        """
        return Rig([self[n] for n in names], self.frame_id, self.source)

    def check_image_size(self, name: str, width: int, height: int) -> None:
        """Check that a stream's image size matches camera ``name``'s calibration.

        Raises:
            CalibrationError: naming the camera, both sizes and the calibration file.
        """
        intr = self[name].intrinsics
        if (int(width), int(height)) != (intr.width, intr.height):
            where = str(Path(self.source) / f"{name}.yaml") if self.source else f"camera {name}"
            raise CalibrationError(
                f"{where}: image_width/image_height: {intr.width}x{intr.height} calibrated, "
                f"but the {name} stream delivers {int(width)}x{int(height)}"
            )

    def baselines(self) -> np.ndarray:
        """(N, N) distances between the cameras' optical centres, m."""
        c = np.array([cam.center for cam in self._cameras])
        return np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2)


def _looks_like_camera_info(doc: Any) -> bool:
    return isinstance(doc, Mapping) and "camera_matrix" in doc


def load_rig(calib_dir: str | Path) -> Rig:
    """Load a calibration folder: ``extrinsics.yaml`` plus one ``<camera>.yaml`` per camera.

    Other YAML files in the folder that are not camera_info files (no
    ``camera_matrix``) are ignored, so the folder can hold survey data too.

    Raises:
        CalibrationError: a missing folder or file, any bad field, a camera in
            ``extrinsics.yaml`` without ``<camera>.yaml`` or a camera_info file
            without an entry in ``extrinsics.yaml``.
    """
    root = Path(calib_dir)
    if not root.is_dir():
        raise CalibrationError(f"{root}: no such calibration folder")
    ext_path = root / EXTRINSICS_FILE
    if not ext_path.is_file():
        raise CalibrationError(
            f"{ext_path}: missing (where each camera is: position + orientation)"
        )
    frame_id, poses = load_extrinsics(ext_path)
    cameras = []
    for name, pose in poses.items():
        info_path = root / f"{name}.yaml"
        if not info_path.is_file():
            raise CalibrationError(
                f"{ext_path}: cameras.{name}: no intrinsics file {info_path} for this camera"
            )
        cameras.append(Camera(name, load_camera_info(info_path), pose))
    for path in sorted(root.glob("*.yaml")):
        if path.name == EXTRINSICS_FILE or path.stem in poses:
            continue
        if _looks_like_camera_info(_read_yaml(path)):
            raise CalibrationError(
                f"{path}: camera {path.stem} has intrinsics but no entry in {ext_path} (cameras.{path.stem})"
            )
    return Rig(cameras, frame_id, str(root))


def save_rig(calib_dir: str | Path, rig: Rig) -> None:
    """Write ``rig`` as a calibration folder (``<camera>.yaml`` each, ``extrinsics.yaml``).

    Raises:
        CalibrationError: if a file cannot be written.
    """
    root = Path(calib_dir)
    for cam in rig.cameras:
        save_camera_info(root / f"{cam.name}.yaml", cam.intrinsics)
    save_extrinsics(root / EXTRINSICS_FILE, {c.name: c.pose for c in rig.cameras}, rig.frame_id)
