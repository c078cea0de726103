"""Surveyed extrinsics: camera poses from control points (Yang et al. 2016, NIR landing, 2.2).

Control points (lamps, targets) are measured in the world frame by a total
station or GNSS (CSV ``name,x,y,z``) and seen by the cameras. Per camera:

1. DLT initial pose (paper step 5) on *bearings*, so it holds for distorted and
   fisheye lenses alike: every sighting gives ``b x (P X) = 0`` with ``b`` the
   undistorted unit ray and ``P = [R^T | -R^T C]`` (Hartley & Zisserman 7.1 with
   the world points normalised, 4.4.4). Needs >= 6 non-coplanar points; coplanar
   sets fall back to OpenCV's SQPnP on the normalised coordinates.
2. Levenberg-Marquardt refinement of the pose (paper step 6) on the raw pixel
   residuals with the full camera model and the analytic ``J_pose`` of
   :meth:`Camera.project_jacobian`.
3. Leave-one-out check as the paper's Table 6: each control point is
   triangulated from every camera whose pose was re-estimated *without* that
   point, and the error against its surveyed position is reported in metres.

Pixel positions come from a CSV (``camera,name,u,v``) or from bright spots in a
calibration image found with the spot detector and named through a rough
initial pose (nearest projection) or the user's order (left to right).

Errors raise :class:`ExtrinsicsError` naming the file, camera or point.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from ..camera import Camera, CameraError, Intrinsics, Pose
from ..errors import UserError
from ..triangulation import triangulate

# A DLT needs 11 degrees of freedom: 6 points in general position.
MIN_POINTS_DLT = 6
# Points whose third singular value of the centred cloud is below this fraction of
# the first are coplanar for the DLT (its 12-parameter solution is then not unique).
PLANAR_RATIO = 1e-3
_LM_MAX_ITER = 100
_LM_STEP_TOL = 1e-12


class ExtrinsicsError(UserError, ValueError):
    """Control points, pixel positions or a pose fit are unusable; names the file/camera/point."""


@dataclass(frozen=True)
class ControlPoints:
    """Surveyed points: ``names`` (N,) and world positions ``xyz`` (N, 3), m."""

    names: tuple[str, ...]
    xyz: np.ndarray

    def index(self, names: Sequence[str]) -> np.ndarray:
        """Row of each name in ``names``.

        Raises:
            ExtrinsicsError: for a name that was not surveyed.
        """
        lookup = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in lookup]
        if missing:
            raise ExtrinsicsError(
                f"control point {missing[0]!r} has pixels but no surveyed position "
                f"(surveyed: {', '.join(self.names)})"
            )
        return np.array([lookup[n] for n in names], dtype=np.int64)


@dataclass(frozen=True)
class Sightings:
    """One camera's view of control points: ``names`` (M,) and raw pixels ``uv`` (M, 2)."""

    names: tuple[str, ...]
    uv: np.ndarray


@dataclass(frozen=True)
class PoseFit:
    """A camera's calibrated pose and how well it explains its control points.

    ``residuals`` (M, 2) px are projection minus measurement per point of
    ``names``; ``position_sigma`` (3,) m is the 1-sigma position uncertainty from
    the Gauss-Newton covariance scaled by the residual variance; ``method`` says how
    the initial pose was found (``dlt``, ``sqpnp`` or ``initial``).
    """

    camera: Camera
    names: tuple[str, ...]
    residuals: np.ndarray
    rms_px: float
    position_sigma: np.ndarray
    iterations: int
    method: str


@dataclass(frozen=True)
class LeaveOneOut:
    """Table 6 of the NIR landing paper: each point triangulated from the other points'
    calibration. ``error`` (N, 3) m is triangulated minus surveyed (NaN where the
    point could not be triangulated: fewer than two cameras kept a pose without it);
    ``n_cameras`` (N,) how many cameras took part."""

    names: tuple[str, ...]
    surveyed: np.ndarray
    triangulated: np.ndarray
    error: np.ndarray
    n_cameras: np.ndarray

    @property
    def distance(self) -> np.ndarray:
        return np.linalg.norm(self.error, axis=1)


@dataclass
class ExtrinsicsResult:
    """Every camera's fit, the leave-one-out table, and the cameras that failed (with why)."""

    fits: dict[str, PoseFit]
    loo: LeaveOneOut | None
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def poses(self) -> dict[str, Pose]:
        return {name: fit.camera.pose for name, fit in self.fits.items()}


# ------------------------------------------------------------------------ files


def _csv_rows(path: Path, required: tuple[str, ...]) -> list[tuple[int, dict[str, str]]]:
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in required if c not in header]
            if missing:
                raise ExtrinsicsError(
                    f"{path}: header: missing column {missing[0]!r} (expected {','.join(required)})"
                )
            reader.fieldnames = header
            return [(i + 2, row) for i, row in enumerate(reader)]
    except FileNotFoundError as exc:
        raise ExtrinsicsError(f"{path}: no such file") from exc
    except OSError as exc:
        raise ExtrinsicsError(f"{path}: cannot read: {exc.strerror or exc}") from exc


def _float(row: Mapping[str, str], key: str, path: Path, line: int) -> float:
    text = (row.get(key) or "").strip()
    try:
        value = float(text)
    except ValueError:
        raise ExtrinsicsError(
            f"{path}:{line}: column {key}: expected a number, got {text!r}"
        ) from None
    if not math.isfinite(value):
        raise ExtrinsicsError(f"{path}:{line}: column {key}: non-finite number {text!r}")
    return value


def read_control_points(path: str | Path) -> ControlPoints:
    """Read a control-point CSV ``name,x,y,z`` (world frame, m).

    Raises:
        ExtrinsicsError: missing file or column, a bad number, an empty or repeated name,
            or no rows.
    """
    path = Path(path)
    names: list[str] = []
    xyz: list[tuple[float, float, float]] = []
    for line, row in _csv_rows(path, ("name", "x", "y", "z")):
        name = (row.get("name") or "").strip()
        if not name:
            raise ExtrinsicsError(f"{path}:{line}: column name is empty")
        if name in names:
            raise ExtrinsicsError(f"{path}:{line}: control point {name!r} listed twice")
        names.append(name)
        xyz.append(tuple(_float(row, k, path, line) for k in "xyz"))  # type: ignore[arg-type]
    if not names:
        raise ExtrinsicsError(f"{path}: no control points")
    return ControlPoints(tuple(names), np.array(xyz, dtype=np.float64))


def read_sightings(path: str | Path) -> dict[str, Sightings]:
    """Read a pixel CSV ``camera,name,u,v`` (raw pixels): ``{camera: Sightings}`` in file order.

    Raises:
        ExtrinsicsError: missing file or column, a bad number, an empty field, or a point
            listed twice for one camera.
    """
    path = Path(path)
    per: dict[str, tuple[list[str], list[tuple[float, float]]]] = {}
    for line, row in _csv_rows(path, ("camera", "name", "u", "v")):
        cam = (row.get("camera") or "").strip()
        name = (row.get("name") or "").strip()
        if not cam or not name:
            raise ExtrinsicsError(
                f"{path}:{line}: column {'camera' if not cam else 'name'} is empty"
            )
        names, uv = per.setdefault(cam, ([], []))
        if name in names:
            raise ExtrinsicsError(f"{path}:{line}: camera {cam}: point {name!r} listed twice")
        names.append(name)
        uv.append((_float(row, "u", path, line), _float(row, "v", path, line)))
    if not per:
        raise ExtrinsicsError(f"{path}: no pixel positions")
    return {c: Sightings(tuple(n), np.array(uv, dtype=np.float64)) for c, (n, uv) in per.items()}


# ---------------------------------------------------------------- pose finding


def _bearings(intr: Intrinsics, uv: np.ndarray) -> np.ndarray:
    cam = Camera(intr.name or "camera", intr, Pose(np.zeros(3), np.eye(3)))
    return cam.bearings(uv)


def dlt_pose(intr: Intrinsics, xyz: np.ndarray, uv: np.ndarray) -> Pose:
    """Initial pose from >= 6 non-coplanar control points by the bearing DLT.

    Raises:
        ExtrinsicsError: too few points, coplanar points, pixels that do not undistort,
            or a degenerate solution.
    """
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    b = _bearings(intr, uv)
    ok = np.all(np.isfinite(b), axis=1)
    if ok.sum() < MIN_POINTS_DLT:
        raise ExtrinsicsError(
            f"DLT needs {MIN_POINTS_DLT} control points with usable pixels, got {int(ok.sum())}"
        )
    X, b = xyz[ok], b[ok]
    mean = X.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((X - mean) ** 2, axis=1)) / 3.0)) or 1.0
    sv = np.linalg.svd((X - mean) / scale, compute_uv=False)
    if sv[2] < PLANAR_RATIO * sv[0]:
        raise ExtrinsicsError("DLT: the control points are coplanar (need points off the plane)")
    Xh = np.hstack([(X - mean) / scale, np.ones((X.shape[0], 1))])  # Hartley normalisation
    # b x (P Xh) = 0 -> [b]x kron(I3, Xh^T) p = 0 with p = P.ravel() (row-major).
    A = np.einsum("nij,njk->nik", _skew(b), _kron_rows(Xh))
    _, _, vt = np.linalg.svd(A.reshape(-1, 12))
    P = vt[-1].reshape(3, 4)
    depth = np.einsum("ij,nj->ni", P, Xh)
    if np.sum(np.einsum("ni,ni->n", depth, b)) < 0:  # points must lie in front along b
        P = -P
    M = P[:, :3]
    U, S, Vt = np.linalg.svd(M)
    Rt = U @ Vt
    if np.linalg.det(Rt) < 0 or not S[2] > 1e-9 * S[0]:
        raise ExtrinsicsError(
            "DLT: degenerate solution (points nearly on a line or a plane through the camera)"
        )
    lam = float(S.mean())
    R = Rt.T
    C_norm = -R @ (P[:, 3] / lam)
    return Pose(mean + scale * C_norm, R)


def _skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros(v.shape[0])
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], axis=1),
            np.stack([v[:, 2], z, -v[:, 0]], axis=1),
            np.stack([-v[:, 1], v[:, 0], z], axis=1),
        ],
        axis=1,
    )


def _kron_rows(Xh: np.ndarray) -> np.ndarray:
    """(N, 3, 12): row i of ``P @ Xh`` as a linear function of ``P.ravel()``."""
    out = np.zeros((Xh.shape[0], 3, 12))
    for i in range(3):
        out[:, i, 4 * i : 4 * i + 4] = Xh
    return out


def sqpnp_pose(intr: Intrinsics, xyz: np.ndarray, uv: np.ndarray) -> Pose:
    """Initial pose for coplanar (or few) points: OpenCV SQPnP on normalised coordinates.

    Raises:
        ExtrinsicsError: fewer than 4 points in front of the lens or no solution.
    """
    b = _bearings(intr, uv)
    ok = np.all(np.isfinite(b), axis=1) & (b[:, 2] > 1e-3)
    if ok.sum() < 4:
        raise ExtrinsicsError(
            f"PnP needs 4 control points in front of the lens, got {int(ok.sum())}"
        )
    xn = b[ok, :2] / b[ok, 2:3]
    found, rvec, tvec = cv2.solvePnP(
        xyz[ok].astype(np.float64), xn.astype(np.float64), np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP
    )
    if not found:
        raise ExtrinsicsError("PnP: no solution")
    Rt, _ = cv2.Rodrigues(rvec)
    return Pose(-Rt.T @ tvec.ravel(), Rt.T)


def refine_pose(
    camera: Camera, xyz: np.ndarray, uv: np.ndarray, max_iter: int = _LM_MAX_ITER
) -> tuple[Camera, np.ndarray, int]:
    """Levenberg-Marquardt on the raw-pixel residuals over the 6 pose parameters.

    Returns the refined camera, the (6, 6) Gauss-Newton normal matrix ``J^T J`` at
    the solution, and the number of iterations.

    Raises:
        ExtrinsicsError: if a control point projects nowhere (behind a pinhole camera)
            at the initial pose.
    """
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)

    def linearise(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        proj, _, J = cam.project_jacobian(xyz)
        return (proj - uv).ravel(), J.reshape(-1, 6)

    r, J = linearise(camera)
    if not np.all(np.isfinite(r)):
        raise ExtrinsicsError(
            f"{camera.name}: a control point is behind the camera at the initial pose"
        )
    cost = float(r @ r)
    lam = 1e-3
    it = 0
    while it < max_iter:
        it += 1
        H = J.T @ J
        g = J.T @ r
        step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
        trial = camera.with_pose(camera.pose.perturbed(step))
        r_t, J_t = linearise(trial)
        cost_t = float(r_t @ r_t) if np.all(np.isfinite(r_t)) else math.inf
        if cost_t < cost:
            camera, r, J = trial, r_t, J_t
            converged = cost - cost_t <= 1e-12 * cost or np.linalg.norm(step) < _LM_STEP_TOL
            cost = cost_t
            lam = max(lam / 10.0, 1e-12)
            if converged:
                break
        else:
            lam *= 10.0
            if lam > 1e12:
                break
    return camera, J.T @ J, it


def fit_camera(
    name: str,
    intr: Intrinsics,
    xyz: np.ndarray,
    sightings: Sightings,
    initial: Pose | None = None,
) -> PoseFit:
    """Calibrate one camera's pose from its control-point sightings (``xyz`` in their order).

    ``initial``: a rough pose to start LM from instead of the DLT (used for the
    leave-one-out refits and when fewer than 6 points are seen).

    Raises:
        ExtrinsicsError: too few points, degenerate geometry, a point behind the camera.
    """
    uv = sightings.uv
    n = uv.shape[0]
    if initial is not None:
        pose0, method = initial, "initial"
    elif n >= MIN_POINTS_DLT:
        try:
            pose0, method = dlt_pose(intr, xyz, uv), "dlt"
        except ExtrinsicsError as exc:
            if "coplanar" not in str(exc):
                raise
            pose0, method = sqpnp_pose(intr, xyz, uv), "sqpnp"
    else:
        raise ExtrinsicsError(
            f"{name}: {n} control points seen, the DLT needs {MIN_POINTS_DLT} "
            "(or give a rough pose with --initial)"
        )
    cam, H, it = refine_pose(Camera(name, intr, pose0), xyz, uv)
    res = (cam.project(xyz) - uv).reshape(-1, 2)
    dof = max(2 * n - 6, 1)
    var = float(np.sum(res**2)) / dof
    try:
        cov = np.linalg.inv(H) * var
        sigma = np.sqrt(np.clip(np.diag(cov)[3:], 0.0, None))
    except np.linalg.LinAlgError:
        sigma = np.full(3, np.nan)
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    return PoseFit(cam, sightings.names, res, rms, sigma, it, method)


def leave_one_out(
    fits: Mapping[str, PoseFit], control: ControlPoints, sightings: Mapping[str, Sightings]
) -> LeaveOneOut:
    """Table 6 check: for every control point, refit each camera that saw it without it
    (from its full-fit pose; needs 6 remaining points) and triangulate the point from
    those cameras' raw pixels. Points seen by fewer than two such cameras come back NaN.
    """
    names = control.names
    cams: list[Camera] = []
    pts: list[int] = []
    uvs: list[np.ndarray] = []
    for k, pname in enumerate(names):
        for cname, fit in fits.items():
            s = sightings[cname]
            if pname not in s.names or len(s.names) - 1 < MIN_POINTS_DLT:
                continue
            keep = np.array([n != pname for n in s.names])
            sub = Sightings(tuple(n for n in s.names if n != pname), s.uv[keep])
            xyz = control.xyz[control.index(sub.names)]
            try:
                refit = fit_camera(cname, fit.camera.intrinsics, xyz, sub, initial=fit.camera.pose)
            except ExtrinsicsError:
                continue
            cams.append(refit.camera)
            pts.append(k)
            uvs.append(s.uv[s.names.index(pname)])
    tri_xyz = np.full((len(names), 3), np.nan)
    n_cams = np.bincount(np.asarray(pts, dtype=np.int64), minlength=len(names))
    if cams:
        tri = triangulate(
            cams,
            np.asarray(pts, dtype=np.int64),
            np.arange(len(cams)),
            np.array(uvs),
            n_points=len(names),
            robust=False,
        )
        tri_xyz = np.where(tri.valid[:, None], tri.points, np.nan)
    return LeaveOneOut(names, control.xyz.copy(), tri_xyz, tri_xyz - control.xyz, n_cams)


def calibrate_extrinsics(
    intrinsics: Mapping[str, Intrinsics],
    control: ControlPoints,
    sightings: Mapping[str, Sightings],
    initial: Mapping[str, Pose] | None = None,
) -> ExtrinsicsResult:
    """Fit every camera of ``sightings``; a camera that cannot be placed is recorded in
    ``failed`` with a one-line reason and the others still calibrated.

    Raises:
        ExtrinsicsError: if no camera at all could be placed.
    """
    fits: dict[str, PoseFit] = {}
    failed: dict[str, str] = {}
    initial = initial or {}
    for name, s in sightings.items():
        if name not in intrinsics:
            failed[name] = f"{name}: no intrinsics (calib/{name}.yaml)"
            continue
        try:
            xyz = control.xyz[control.index(s.names)]
            start = initial.get(name) if len(s.names) < MIN_POINTS_DLT else None
            fits[name] = fit_camera(name, intrinsics[name], xyz, s, initial=start)
        except (ExtrinsicsError, CameraError) as exc:
            failed[name] = f"{name}: {exc}"
    if not fits:
        raise ExtrinsicsError(
            "no camera could be placed: " + "; ".join(failed.values()) if failed else "no sightings"
        )
    loo = leave_one_out(fits, control, {n: sightings[n] for n in fits})
    return ExtrinsicsResult(fits, loo, failed)


# ------------------------------------------------------------- spots in images


def match_spots(
    spots_uv: np.ndarray,
    control: ControlPoints,
    camera: Camera | None = None,
    order: Sequence[str] | None = None,
    gate_px: float = 50.0,
) -> Sightings:
    """Name detected spots: by the nearest projection of each control point through a
    rough pose (``camera``; Hungarian assignment, pairs farther than ``gate_px``
    dropped), or by ``order`` (names of the spots from left to right in the image).

    Raises:
        ExtrinsicsError: neither a camera nor an order, or fewer spots than names in order.
    """
    uv = np.asarray(spots_uv, dtype=np.float64).reshape(-1, 2)
    if order is not None:
        if uv.shape[0] < len(order):
            raise ExtrinsicsError(
                f"{len(order)} control points named in order but only {uv.shape[0]} spots found"
            )
        control.index(order)
        idx = np.lexsort((uv[:, 1], uv[:, 0]))
        if uv.shape[0] > len(order):
            raise ExtrinsicsError(
                f"{uv.shape[0]} spots found for {len(order)} names in order: "
                "cannot tell which are the control points (give a rough pose instead)"
            )
        return Sightings(tuple(order), uv[idx])
    if camera is None:
        raise ExtrinsicsError("naming spots needs a rough initial pose or the points' order")
    proj = camera.project(control.xyz)
    seen = np.all(np.isfinite(proj), axis=1) & camera.in_image(
        np.nan_to_num(proj, nan=-1e9), -gate_px
    )
    if not seen.any() or uv.shape[0] == 0:
        return Sightings((), np.zeros((0, 2)))
    rows = np.flatnonzero(seen)
    d = np.linalg.norm(proj[rows, None, :] - uv[None, :, :], axis=2)
    r, c = linear_sum_assignment(np.minimum(d, 1e6))
    ok = d[r, c] <= gate_px
    r, c = r[ok], c[ok]
    order_rows = np.argsort(rows[r])
    names = tuple(control.names[rows[i]] for i in r[order_rows])
    return Sightings(names, uv[c[order_rows]])
