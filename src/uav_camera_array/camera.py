"""Camera models: pinhole (``plumb_bob``, ``rational_polynomial``) and fisheye ``equidistant``.

Frames and pixels follow CONTRACTS.md: the world frame is ``map`` (ENU); the
camera optical frame is z forward, x right, y down; the centre of the top-left
pixel is (0, 0) and pixel coordinates are raw (distorted). Distortion
coefficients are in OpenCV order, so a ROS ``camera_info`` ``D`` array is used
unchanged:

* ``plumb_bob``: ``k1 k2 p1 p2 k3`` (Brown-Conrady, OpenCV ``projectPoints``);
* ``rational_polynomial``: ``k1 k2 p1 p2 k3 k4 k5 k6`` (OpenCV's rational model);
* ``equidistant``: ``k1 k2 k3 k4`` of OpenCV's fisheye model (Kannala-Brandt),
  theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
  (fisheye anti-UAV paper, eq. 1). Theta is taken as ``atan2(|(x, y)|, z)``
  rather than ``atan(r)`` of the z-divided point, so rays beyond 90 degrees off
  the axis (lenses wider than 180 degrees) project correctly where OpenCV's
  z-division folds them back.

Everything is vectorised over points, float64. Points are ``(N, 3)``, pixels
``(N, 2)``; results are NaN where the model is undefined (behind a pinhole
camera, beyond the fisheye model's monotonic range, pixels that do not
undistort).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import geometry
from .errors import UserError

MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
N_COEFFS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}

# Newton iterations for undistortion: quadratic convergence reaches float64
# precision in 4-6 steps for real lenses; the cap only guards pathological pixels.
_NEWTON_MAX_ITER = 30
# Below this off-axis angle (rad) the fisheye scale uses its theta -> 0 limit;
# above it the direct formula is accurate to float64 (its cancellation error is
# multiplied by rho^2 in the Jacobian).
_FISHEYE_SMALL_THETA = 1e-7


class CameraError(UserError, ValueError):
    """Unusable camera parameters or array shapes; the message names the camera and field."""


def _points(x: np.ndarray, n: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != n:
        raise CameraError(f"{what}: expected an (N, {n}) array, got shape {a.shape}")
    return a


@dataclass(frozen=True, eq=False)
class Intrinsics:
    """Image size, camera matrix and distortion of one camera (a ROS ``camera_info``).

    ``K`` is the 3x3 camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (``s``
    the skew, normally 0); ``D`` the distortion coefficients of ``model`` in OpenCV
    order (5, 8 or 4 of them).

    Raises:
        CameraError: on a non-positive size, a K that is not an upper-triangular
            camera matrix with positive focal lengths, an unknown model, a wrong
            number of coefficients or non-finite values.
    """

    width: int
    height: int
    K: np.ndarray
    model: str
    D: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        who = self.name or "camera"
        if int(self.width) != self.width or int(self.height) != self.height:
            raise CameraError(f"{who}: image size must be integers, got {self.width}x{self.height}")
        if self.width <= 0 or self.height <= 0:
            raise CameraError(f"{who}: image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        K = np.array(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise CameraError(f"{who}: K: expected a 3x3 matrix, got shape {K.shape}")
        if not np.all(np.isfinite(K)):
            raise CameraError(f"{who}: K: non-finite value")
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise CameraError(
                f"{who}: K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}"
            )
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise CameraError(
                f"{who}: K: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}"
            )
        if self.model not in MODELS:
            raise CameraError(
                f"{who}: unknown distortion model {self.model!r} (known: {', '.join(MODELS)})"
            )
        D = np.array(self.D, dtype=np.float64).reshape(-1)
        if D.size != N_COEFFS[self.model]:
            raise CameraError(
                f"{who}: D: model {self.model} takes {N_COEFFS[self.model]} coefficients, got {D.size}"
            )
        if not np.all(np.isfinite(D)):
            raise CameraError(f"{who}: D: non-finite coefficient")
        K.setflags(write=False)
        D.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D)

    @classmethod
    def create(
        cls,
        width: int,
        height: int,
        fx: float,
        fy: float | None = None,
        cx: float | None = None,
        cy: float | None = None,
        model: str = "plumb_bob",
        D: Sequence[float] | np.ndarray | None = None,
        name: str = "",
    ) -> Intrinsics:
        """Intrinsics from focal length(s); the principal point defaults to the image centre
        (``(width - 1) / 2``, ``(height - 1) / 2`` in OpenCV pixel convention), ``D`` to zeros.

        Raises:
            CameraError: as the constructor.
        """
        fy = fx if fy is None else fy
        cx = (width - 1) / 2.0 if cx is None else cx
        cy = (height - 1) / 2.0 if cy is None else cy
        if D is None:
            D = np.zeros(N_COEFFS.get(model, 0))
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(width, height, K, model, np.asarray(D, dtype=np.float64), name)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Intrinsics):
            return NotImplemented
        return (
            self.width == other.width
            and self.height == other.height
            and self.model == other.model
            and self.name == other.name
            and np.array_equal(self.K, other.K)
            and np.array_equal(self.D, other.D)
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def skew(self) -> float:
        return float(self.K[0, 1])

    @property
    def is_fisheye(self) -> bool:
        return self.model == "equidistant"

    @cached_property
    def radial8(self) -> np.ndarray:
        """Pinhole coefficients padded to OpenCV's 8: ``k1 k2 p1 p2 k3 k4 k5 k6``."""
        out = np.zeros(8)
        if not self.is_fisheye:
            out[: self.D.size] = self.D
        out.setflags(write=False)
        return out

    @cached_property
    def max_theta(self) -> float:
        """Largest off-axis angle (rad) the model maps one-to-one onto the image plane.

        Equidistant: the first zero of d theta_d / d theta in (0, pi] (pi if none),
        beyond which eq. 1 folds back and a pixel would have two rays. Pinhole
        models: pi / 2 (the image plane is z = 1).
        """
        if not self.is_fisheye:
            return float(np.pi / 2)
        k1, k2, k3, k4 = self.D
        # d theta_d / d theta = 1 + 3 k1 t + 5 k2 t^2 + 7 k3 t^3 + 9 k4 t^4, t = theta^2
        roots = np.roots([9 * k4, 7 * k3, 5 * k2, 3 * k1, 1.0])
        real = roots[np.abs(roots.imag) < 1e-12].real
        real = real[(real > 0) & (real <= np.pi**2)]
        return float(np.sqrt(real.min())) if real.size else float(np.pi)


def _fisheye_theta_d(D: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fisheye paper eq. 1: theta_d(theta) and its derivative."""
    k1, k2, k3, k4 = D
    t2 = theta * theta
    poly = 1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    dpoly = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    return theta * poly, dpoly


def _pinhole_distort(
    c: np.ndarray, x: np.ndarray, y: np.ndarray, jacobian: bool, rational: bool | None = None
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    """OpenCV's radial (rational) + tangential distortion of normalised (x, y).

    ``c``: the 8 coefficients, scalars or one array each (per-point cameras; then
    ``rational`` says whether any of k4..k6 is non-zero, and rows without them get
    a denominator of exactly 1, so the same results). Returns ``xd, yd`` and, if
    asked, the entries ``(j00, j01 = j10, j11)`` of the symmetric Jacobian
    d(xd, yd)/d(x, y), as separate arrays (cheaper than an (N, 2, 2) stack in the
    Newton loop).
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if rational is None:
        rational = bool(k4 or k5 or k6)
    if rational:
        den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        num = radial
        radial = num / den
    xd = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x2)
    yd = y * radial + p1 * (r2 + 2 * y2) + 2 * p2 * xy
    if not jacobian:
        return xd, yd, None
    drad = k1 + r2 * (2 * k2 + r2 * 3 * k3)  # d radial / d r2
    if rational:
        dden = k4 + r2 * (2 * k5 + r2 * 3 * k6)
        drad = (drad * den - num * dden) / (den * den)
    t = 2 * drad
    j00 = radial + x2 * t + 2 * p1 * y + 6 * p2 * x
    j01 = xy * t + 2 * (p1 * x + p2 * y)
    j11 = radial + y2 * t + 6 * p1 * y + 2 * p2 * x
    return xd, yd, (j00, j01, j11)


@dataclass(frozen=True, eq=False)
class Pose:
    """Where a camera is: ``X_cam = rotation.T @ (X_world - position)``.

    ``position``: (3,) optical centre in the world frame (m); ``rotation``: (3, 3)
    ``R_world_camera`` whose columns are the optical x (right), y (down), z
    (forward) axes in the world frame.

    Raises:
        CameraError: if ``position`` is not 3 finite numbers or ``rotation`` is not a
            rotation matrix (orthonormal, det +1, to 1e-6).
    """

    position: np.ndarray
    rotation: np.ndarray
    # The unit quaternion a pose was read as, so that writing it back reproduces the
    # file's numbers exactly (matrix -> quaternion is exact only to rounding).
    _quaternion: np.ndarray | None = dataclasses.field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        p = np.array(self.position, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise CameraError(f"pose: position: expected 3 finite numbers, got {p.tolist()}")
        R = np.array(self.rotation, dtype=np.float64)
        if not geometry.is_rotation(R):
            raise CameraError("pose: rotation: not a rotation matrix (orthonormal, det +1)")
        p.setflags(write=False)
        R.setflags(write=False)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "rotation", R)

    @classmethod
    def from_quaternion(
        cls, position: Sequence[float] | np.ndarray, q_xyzw: Sequence[float] | np.ndarray
    ) -> Pose:
        """Pose from a position and a quaternion ``(x, y, z, w)`` (tf order), normalised.

        Raises:
            CameraError: on a zero-length quaternion or a bad position.
        """
        q = np.array(q_xyzw, dtype=np.float64).reshape(-1)
        if q.shape != (4,):
            raise CameraError(f"pose: orientation: expected [qx, qy, qz, qw], got {q.tolist()}")
        n = float(np.linalg.norm(q))
        # Leave an already-unit quaternion's bits alone: re-dividing by a norm one ulp
        # off 1 would make a read-write-read cycle drift in the last digit.
        if abs(n - 1.0) > 4 * np.finfo(np.float64).eps and n > 0 and np.isfinite(n):
            q = q / n
        try:
            R = geometry.quaternion_to_matrix(q)
        except geometry.GeometryError as exc:
            raise CameraError(f"pose: orientation: {exc}") from exc
        pose = cls(np.asarray(position, dtype=np.float64), R)
        q.setflags(write=False)
        object.__setattr__(pose, "_quaternion", q)
        return pose

    @classmethod
    def look_at(
        cls,
        position: Sequence[float] | np.ndarray,
        target: Sequence[float] | np.ndarray,
        up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    ) -> Pose:
        """Camera at ``position`` with its optical z axis towards ``target`` and image y down
        (see :func:`uav_camera_array.geometry.look_at_rotation` for the zenith case).

        Raises:
            CameraError: if ``target`` equals ``position``.
        """
        try:
            R = geometry.look_at_rotation(position, target, up)
        except geometry.GeometryError as exc:
            raise CameraError(f"pose: {exc}") from exc
        return cls(np.asarray(position, dtype=np.float64), R)

    def quaternion(self) -> np.ndarray:
        """Orientation as a unit quaternion ``(x, y, z, w)``: the one the pose was made
        from by :meth:`from_quaternion` (normalised), otherwise the one with ``w >= 0``."""
        if self._quaternion is not None:
            return self._quaternion.copy()
        return geometry.matrix_to_quaternion(self.rotation)

    def perturbed(self, delta: Sequence[float] | np.ndarray) -> Pose:
        """The pose moved by ``delta = [dtheta (3), dC (3)]``, the parameters of
        :meth:`Camera.project_jacobian`'s ``J_pose``: ``R <- exp(dtheta) R``, ``C <- C + dC``."""
        d = np.asarray(delta, dtype=np.float64).reshape(6)
        return Pose(self.position + d[3:], geometry.rotvec_to_matrix(d[:3]) @ self.rotation)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Pose):
            return NotImplemented
        return np.array_equal(self.position, other.position) and np.array_equal(
            self.rotation, other.rotation
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated camera: intrinsics plus its pose in the world frame."""

    name: str
    intrinsics: Intrinsics
    pose: Pose

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.name == other.name
            and self.intrinsics == other.intrinsics
            and self.pose == other.pose
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays

    def with_pose(self, pose: Pose) -> Camera:
        """The same camera moved to ``pose``."""
        return dataclasses.replace(self, pose=pose)

    @property
    def center(self) -> np.ndarray:
        """(3,) optical centre in the world frame (``pose.position``)."""
        return self.pose.position

    @property
    def focal_px(self) -> float:
        """Mean focal length in pixels, ``(fx + fy) / 2``."""
        return 0.5 * (self.intrinsics.fx + self.intrinsics.fy)

    # ------------------------------------------------------------------ frames

    def world_to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points to the optical frame: ``R^T (X - C)``.

        Raises:
            CameraError: if the input is not (N, 3).
        """
        X = _points(points_world, 3, f"{self.name}: world_to_camera")
        with np.errstate(invalid="ignore"):  # (inf * 0 of a point at infinity: NaN)
            return (X - self.pose.position) @ self.pose.rotation

    def camera_to_world(self, points_camera: np.ndarray) -> np.ndarray:
        """(N, 3) optical-frame points to the world frame: ``R X + C``.

        Raises:
            CameraError: if the input is not (N, 3).
        """
        X = _points(points_camera, 3, f"{self.name}: camera_to_world")
        return X @ self.pose.rotation.T + self.pose.position

    # -------------------------------------------------------------- projection

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points to (N, 2) raw pixels; NaN where the model is undefined.

        Raises:
            CameraError: if the input is not (N, 3).
        """
        return self.project_camera(self.world_to_camera(points_world))

    def project_camera(self, points_camera: np.ndarray) -> np.ndarray:
        """(N, 3) optical-frame points to (N, 2) raw pixels; NaN where undefined.

        Raises:
            CameraError: if the input is not (N, 3).
        """
        Xc = _points(points_camera, 3, f"{self.name}: project_camera")
        uv, _ = self._project(Xc, jacobian=False)
        return uv

    def project_camera_jacobian(self, points_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) and their Jacobian d uv / d X_cam (N, 2, 3); NaN where undefined.

        Raises:
            CameraError: if the input is not (N, 3).
        """
        Xc = _points(points_camera, 3, f"{self.name}: project_camera_jacobian")
        uv, J = self._project(Xc, jacobian=True)
        assert J is not None
        return uv, J

    def project_jacobian(
        self, points_world: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels with their Jacobians w.r.t. the world point and the camera pose.

        Returns ``uv`` (N, 2), ``J_point`` (N, 2, 3) = d uv / d X_world and ``J_pose``
        (N, 2, 6) = d uv / d [dtheta, dC], where the pose is perturbed as
        ``R <- exp([dtheta]x) R`` (dtheta a world-frame rotation vector) and
        ``C <- C + dC`` (see :meth:`Pose.perturbed`). NaN where undefined.

        Raises:
            CameraError: if the input is not (N, 3).
        """
        Xw = _points(points_world, 3, f"{self.name}: project_jacobian")
        R = self.pose.rotation
        d = Xw - self.pose.position
        # (A point at infinity, or one whose projection overflows: inf * 0 is NaN.)
        with np.errstate(invalid="ignore", over="ignore"):
            uv, Jc = self._project(d @ R, jacobian=True)
            assert Jc is not None
            n = Xw.shape[0]
            # One GEMM, not N small ones.
            J_point = (Jc.reshape(2 * n, 3) @ R.T).reshape(n, 2, 3)
            # X_cam(dtheta) = R^T exp(-[dtheta]x) d  ->  d X_cam / d dtheta = R^T [d]x, and
            # a row vector a times [d]x is a x d.
            a0, a1, a2 = J_point[:, :, 0], J_point[:, :, 1], J_point[:, :, 2]
            d0, d1, d2 = d[:, 0:1], d[:, 1:2], d[:, 2:3]
            J_rot = np.stack([a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0], axis=2)
        return uv, J_point, np.concatenate([J_rot, -J_point], axis=2)

    def _project(self, Xc: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        # Points behind the camera and the zero-divisions of the fisheye's centre
        # are masked below; a point next to the camera's plane, far off the image,
        # can overflow the distortion polynomial or the pixel scaling: an infinite
        # or NaN pixel and Jacobian. None of them prints a warning.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._project_unchecked(Xc, jacobian)

    def _project_unchecked(
        self, Xc: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        intr = self.intrinsics
        X, Y, Z = Xc[:, 0], Xc[:, 1], Xc[:, 2]
        if intr.is_fisheye:
            xd, yd, Jd, valid = self._fisheye_distort(X, Y, Z, jacobian)
        else:
            valid = Z > 0
            iz = 1.0 / np.where(valid, Z, 1.0)
            x, y = X * iz, Y * iz
            xd, yd, Jn = _pinhole_distort(intr.radial8, x, y, jacobian)
            if jacobian:
                assert Jn is not None
                j00, j01, j11 = Jn
                # Jn @ d(x, y)/d X_cam, with d(x, y)/d X_cam = [[1, 0, -x], [0, 1, -y]] / Z
                a = j00 * iz
                b = j01 * iz
                c = j11 * iz
                Jd = (a, b, -(a * x + b * y), b, c, -(b * x + c * y))
            else:
                Jd = None
        uv = np.empty(X.shape + (2,))
        uv[:, 0] = intr.fx * xd + intr.cx
        if intr.skew:
            uv[:, 0] += intr.skew * yd
        uv[:, 1] = intr.fy * yd + intr.cy
        all_valid = bool(valid.all())
        if not all_valid:
            uv[~valid] = np.nan
        if not jacobian:
            return uv, None
        assert Jd is not None
        # K[:2, :2] @ d(xd, yd)/d X_cam, K upper triangular; the six entries are built
        # as flat arrays and interleaved once (cheaper than (N, 2, 3) intermediates).
        d00, d01, d02, d10, d11, d12 = Jd
        fx, fy, sk = intr.fx, intr.fy, intr.skew
        if sk:
            row0 = (fx * d00 + sk * d10, fx * d01 + sk * d11, fx * d02 + sk * d12)
        else:
            row0 = (fx * d00, fx * d01, fx * d02)
        J = np.stack((*row0, fy * d10, fy * d11, fy * d12), axis=1).reshape(-1, 2, 3)
        if not all_valid:
            J[~valid] = np.nan
        return uv, J

    def _fisheye_distort(
        self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...] | None, np.ndarray]:
        # Fisheye paper eq. 1 with theta = atan2(rho, Z), valid on the whole sphere
        # up to max_theta (OpenCV's atan(r) of X/Z folds rays beyond 90 degrees).
        intr = self.intrinsics
        rho2 = X * X + Y * Y
        rho = np.sqrt(rho2)
        n2 = rho2 + Z * Z
        theta = np.arctan2(rho, Z)
        theta_d, dtheta_d = _fisheye_theta_d(intr.D, theta)
        small = theta < _FISHEYE_SMALL_THETA
        valid = (n2 > 0) & (theta < intr.max_theta) & (rho > 0) | ((rho == 0) & (Z > 0))
        safe_rho = np.where(small, 1.0, rho)
        n = np.sqrt(n2)
        # s = theta_d / rho -> 1 / n as theta -> 0
        s = np.where(small, 1.0 / n, theta_d / safe_rho)
        xd, yd = s * X, s * Y
        if not jacobian:
            return xd, yd, None, valid
        # q = (ds/drho) / rho = (theta_d' sin cos - theta_d) / rho^3 -> (2 k1 - 2/3) / n^3
        sincos = Z * rho / n2
        q = np.where(
            small,
            (2 * intr.D[0] - 2.0 / 3.0) / (n2 * n),
            (dtheta_d * sincos - theta_d) / (safe_rho * safe_rho * safe_rho),
        )
        dz = -dtheta_d / n2  # ds / dZ
        xq, yq = X * q, Y * q
        xyq = Y * xq
        return xd, yd, (s + X * xq, xyq, X * dz, xyq, s + Y * yq, Y * dz), valid

    # ------------------------------------------------------------ back-projection

    def _image_plane(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw pixels to distorted normalised coordinates: K^-1 (u, v, 1)."""
        intr = self.intrinsics
        yd = (uv[:, 1] - intr.cy) / intr.fy
        if not intr.skew:
            # (No 0 * yd term: it is NaN, with a RuntimeWarning, for an infinite pixel.)
            return (uv[:, 0] - intr.cx) / intr.fx, yd
        with np.errstate(invalid="ignore"):  # (inf - inf of an infinite pixel: NaN)
            xd = (uv[:, 0] - intr.cx - intr.skew * yd) / intr.fx
        return xd, yd

    def _undistort_pinhole(self, xd: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = np.asarray(self.intrinsics.radial8, dtype=np.float64)
        if not np.any(c):
            return xd.copy(), yd.copy()
        return _undistort_pinhole_rows(c, xd, yd, bool(np.any(c[5:])))

    def _fisheye_theta(self, theta_d: np.ndarray, clip: bool = False) -> np.ndarray:
        """Invert eq. 1 by Newton: the off-axis angle of a distorted radius theta_d.

        NaN beyond theta_d(max_theta), unless ``clip`` (then max_theta).
        """
        intr = self.intrinsics
        tmax = intr.max_theta
        td_max, _ = _fisheye_theta_d(intr.D, np.array(tmax))
        outside = theta_d > td_max
        target = np.minimum(theta_d, td_max)
        theta = np.clip(target, 0.0, tmax)
        with np.errstate(invalid="ignore", divide="ignore"):
            for _ in range(_NEWTON_MAX_ITER):
                f, df = _fisheye_theta_d(intr.D, theta)
                step = (f - target) / df
                # theta_d is increasing on [0, max_theta]: clipping keeps Newton there.
                new = np.clip(theta - np.where(np.isfinite(step), step, 0.0), 0.0, tmax)
                done = not np.any(np.abs(new - theta) > 1e-15 * (1 + theta))
                theta = new
                if done:
                    break
            f, _ = _fisheye_theta_d(intr.D, theta)
        bad = ~(np.abs(f - target) <= 1e-12 * (1 + target))
        if not clip:
            bad |= outside
        theta = theta.copy()
        theta[bad] = np.nan
        return theta

    def bearings(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels to (N, 3) unit ray directions in the optical frame.

        Undistorts by Newton iterations (vectorised); NaN for pixels that do not
        undistort (outside the fisheye model's image circle, past the fold of a
        pinhole distortion polynomial).

        Raises:
            CameraError: if the input is not (N, 2).
        """
        uv = _points(uv, 2, f"{self.name}: bearings")
        xd, yd = self._image_plane(uv)
        if not self.intrinsics.is_fisheye:
            x, y = self._undistort_pinhole(xd, yd)
            return geometry.unit(np.stack([x, y, np.ones_like(x)], axis=1))
        rd = np.hypot(xd, yd)
        theta = self._fisheye_theta(rd)
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(rd > 0, np.sin(theta) / np.where(rd > 0, rd, 1.0), 0.0)
        b = np.stack([k * xd, k * yd, np.cos(theta)], axis=1)
        b[np.isnan(theta)] = np.nan
        return b

    def rays(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays through raw pixels in the world frame: ``origin`` (3,), ``directions`` (N, 3) unit.

        Raises:
            CameraError: if the input is not (N, 2).
        """
        return self.pose.position.copy(), self.bearings(uv) @ self.pose.rotation.T

    def normalized(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels to undistorted normalised coordinates ``(x/z, y/z)``.

        Meant for the pinhole models (DLT, fundamental matrices). For a fisheye it is
        the same central projection of the bearing, NaN for rays 90 degrees or more
        off the axis.

        Raises:
            CameraError: if the input is not (N, 2).
        """
        uv = _points(uv, 2, f"{self.name}: normalized")
        if not self.intrinsics.is_fisheye:
            x, y = self._undistort_pinhole(*self._image_plane(uv))
            return np.stack([x, y], axis=1)
        b = self.bearings(uv)
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(b[:, 2] > 0, b[:, 2], np.nan)
            return b[:, :2] / z[:, None]

    # ------------------------------------------------------------------ image

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) whether raw pixels lie on the sensor, at least ``margin`` px inside its edge.

        The sensor spans [-0.5, width - 0.5] x [-0.5, height - 0.5] (pixel centres at
        integers); NaN pixels are outside.

        Raises:
            CameraError: if the input is not (N, 2).
        """
        uv = _points(uv, 2, f"{self.name}: in_image")
        w, h = self.intrinsics.width, self.intrinsics.height
        u, v = uv[:, 0], uv[:, 1]
        lo = -0.5 + margin
        return (u >= lo) & (v >= lo) & (u <= w - 0.5 - margin) & (v <= h - 0.5 - margin)

    def fov_deg(self) -> tuple[float, float, float]:
        """Horizontal, vertical and diagonal field of view in degrees.

        Each is the sum of the off-axis angles of two opposite sensor edges (through
        the principal point; corners for the diagonal), so fisheye fields wider
        than 180 degrees come out right. A fisheye edge outside the model's image
        circle counts as ``max_theta``.
        """
        intr = self.intrinsics
        w, h = intr.width - 0.5, intr.height - 0.5
        cx = min(max(intr.cx, -0.5), w)
        cy = min(max(intr.cy, -0.5), h)
        edges = np.array(
            [[-0.5, cy], [w, cy], [cx, -0.5], [cx, h], [-0.5, -0.5], [w, h]],
            dtype=np.float64,
        )
        theta = self._off_axis(edges)
        fov = np.degrees(theta[0::2] + theta[1::2])
        return float(fov[0]), float(fov[1]), float(fov[2])

    def _off_axis(self, uv: np.ndarray) -> np.ndarray:
        if self.intrinsics.is_fisheye:
            xd, yd = self._image_plane(uv)
            return self._fisheye_theta(np.hypot(xd, yd), clip=True)
        b = self.bearings(uv)
        return np.arccos(np.clip(b[:, 2], -1.0, 1.0))

    def projection_matrix(self) -> np.ndarray:
        """(3, 4) ``K [R^T | -R^T C]`` of the pinhole part (for DLT on undistorted pixels).

        Raises:
            CameraError: for the fisheye model, which has no projection matrix; use
                :meth:`bearings` / :meth:`normalized` instead.
        """
        if self.intrinsics.is_fisheye:
            raise CameraError(
                f"{self.name}: projection_matrix: the equidistant fisheye model has none"
            )
        Rt = self.pose.rotation.T
        return self.intrinsics.K @ np.hstack([Rt, -(Rt @ self.pose.position)[:, None]])


class CameraBank:
    """Several cameras' models stacked so that sightings of all of them go through one call.

    Hot loops (association, triangulation) handle a few dozen sightings spread
    over up to 16 cameras per frame set; calling each :class:`Camera` in turn
    costs more in per-call overhead than in arithmetic. Here the pinhole
    models' parameters are gathered per sighting and the same formulas as
    :class:`Camera` run once over all of them (the same arithmetic in the same
    order: bearings are those of the per-camera methods bit for bit, projections
    to rounding, as the world-to-camera rotation is summed per row); fisheye
    cameras go through their own :class:`Camera` methods, one call each. A bank of
    distortion-free pinhole cameras (``linear``) also projects through
    :class:`PinholeProjector` and computes rays from ``R K^-1``: the same results
    to rounding in a few calls.

    ``cam`` arguments index the ``cameras`` list the bank was built from.
    """

    def __init__(self, cameras: Sequence[Camera]) -> None:
        """Raises CameraError for an empty list."""
        self.cameras = tuple(cameras)
        if not self.cameras:
            raise CameraError("camera bank: empty camera list")
        intr = [c.intrinsics for c in self.cameras]
        self.R = np.stack([np.asarray(c.pose.rotation, np.float64) for c in self.cameras])
        self.C = np.stack([np.asarray(c.pose.position, np.float64) for c in self.cameras])
        self.fx = np.array([i.fx for i in intr])
        self.fy = np.array([i.fy for i in intr])
        self.cx = np.array([i.cx for i in intr])
        self.cy = np.array([i.cy for i in intr])
        self.skew = np.array([i.skew for i in intr])
        self.focal = 0.5 * (self.fx + self.fy)
        self.fisheye = np.array([i.is_fisheye for i in intr], bool)
        self.any_fisheye = bool(self.fisheye.any())
        # (8, n): each coefficient a row, gathered per sighting as contiguous arrays.
        self.radial8 = np.ascontiguousarray(np.stack([i.radial8 for i in intr]).T)
        self.distorted = bool(np.any(self.radial8[:, ~self.fisheye]))
        self.rational = bool(np.any(self.radial8[5:][:, ~self.fisheye]))
        self.any_skew = bool(np.any(self.skew))
        # Distortion-free pinhole rigs project linearly in homogeneous coordinates:
        # uv = (h0, h1) / h2 with h = K R^T (X - C), so one 3x3 product per camera,
        # K R^T, holds all of a sighting's model (see :meth:`pinhole_projector`).
        self.linear = not (self.any_fisheye or self.distorted)
        K = np.zeros((len(self.cameras), 3, 3))
        K[:, 0, 0], K[:, 0, 1], K[:, 0, 2] = self.fx, self.skew, self.cx
        K[:, 1, 1], K[:, 1, 2], K[:, 2, 2] = self.fy, self.cy, 1.0
        self.KRt = K @ self.R.transpose(0, 2, 1)
        # Its inverse R K^-1 takes a pixel (u, v, 1) to a world-frame ray (see rays);
        # only used (and formed) where ``linear``.
        self.RKinv = self.R @ np.linalg.inv(K) if self.linear else None
        # Component-major copies (camera index last) that PinholeProjector gathers from.
        self._KRt_cm = np.ascontiguousarray(self.KRt.transpose(1, 2, 0))  # (3, 3, n)
        self._C_cm = np.ascontiguousarray(self.C.T)  # (3, n)

    _cache: dict[tuple[int, ...], CameraBank] = {}

    @classmethod
    def of(cls, cameras: Sequence[Camera]) -> CameraBank:
        """The bank of ``cameras``, built once per list of camera objects (the cameras are
        immutable; the few most recent lists are kept).

        Raises CameraError for an empty list.
        """
        key = tuple(map(id, cameras))
        bank = cls._cache.get(key)
        # The bank holds its cameras, so their ids cannot be reused while it is cached:
        # the same ids are the same camera objects.
        if bank is None:
            bank = cls(cameras)
            if len(cls._cache) >= 16:
                cls._cache.pop(next(iter(cls._cache)))
            cls._cache[key] = bank
        return bank

    def pinhole_projector(self, cam: np.ndarray) -> PinholeProjector:
        """A :class:`PinholeProjector` of sightings ``cam`` (needs ``linear``: no distortion,
        no fisheye; raises CameraError otherwise)."""
        return PinholeProjector(self, cam)

    def _pinhole_rows(self, cam: np.ndarray) -> np.ndarray:
        return np.flatnonzero(~self.fisheye[cam]) if self.any_fisheye else slice(None)

    def bearings(self, cam: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """(M, 2) raw pixels seen by cameras ``cam`` (M,) to (M, 3) unit optical-frame rays.

        As :meth:`Camera.bearings` row by row (NaN for pixels that do not undistort).
        Raises nothing: shapes are not checked (a hot path; the callers validate
        their input once).
        """
        cam = np.asarray(cam, np.int64)
        out = np.empty((cam.shape[0], 3))
        rows = self._pinhole_rows(cam)
        c = cam[rows]
        # (take: the same gathers as indexing, without its per-call overhead)
        yd = (uv[rows, 1] - self.cy.take(c)) / self.fy.take(c)
        if self.any_skew:
            with np.errstate(invalid="ignore"):  # (inf - inf of an infinite pixel: NaN)
                xd = (uv[rows, 0] - self.cx.take(c) - self.skew.take(c) * yd) / self.fx.take(c)
        else:
            # (No 0 * yd term: it is NaN, with a RuntimeWarning, for an infinite pixel.)
            xd = (uv[rows, 0] - self.cx.take(c)) / self.fx.take(c)
        if self.distorted:
            x, y = _undistort_pinhole_rows(self.radial8[:, c], xd, yd, self.rational)
        else:
            x, y = xd, yd
        # geometry.unit of (x, y, 1), written out per component (its norm is >= 1).
        with np.errstate(over="ignore", invalid="ignore"):
            n = np.sqrt(x * x + y * y + 1.0)
            b = np.stack([x / n, y / n, 1.0 / n], axis=1)
        if not np.maximum.reduce(n, initial=0.0) < np.inf:  # (NaN fails too: one C call)
            # An infinite pixel, or one so far off that |(x, y)|^2 overflows: no ray
            # (NaN, as the pixels a distorted model cannot undistort), not (0, 0, 0).
            b[~(n < np.inf)] = np.nan
        if not self.any_fisheye:
            return b
        out[rows] = b
        for k in np.unique(cam[self.fisheye[cam]]):
            sel = np.flatnonzero(cam == k)
            out[sel] = self.cameras[k].bearings(uv[sel])
        return out

    def rays(self, cam: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """(M, 3) unit world-frame rays of raw pixels ``uv`` seen by cameras ``cam``
        (:meth:`bearings` rotated by each camera's ``R``; NaN where they are).

        A ``linear`` bank's rays are ``R K^-1 (u, v, 1)`` normalised: the same to
        rounding, in a few calls instead of the bearings' and the rotation's dozens.
        """
        cam = np.asarray(cam, np.int64)
        if self.linear:
            Q = self.RKinv.take(cam, axis=0)
            h = np.einsum("lij,lj->li", Q[:, :, :2], uv) + Q[:, :, 2]
            # (R^T h = K^-1 (u, v, 1) has third component 1, so |h| >= 1: no zero division.)
            with np.errstate(over="ignore", invalid="ignore"):
                n = np.sqrt(np.einsum("ij,ij->i", h, h))
                d = h / n[:, None]
            if not np.maximum.reduce(n, initial=0.0) < np.inf:
                d[~(n < np.inf)] = (
                    np.nan
                )  # (as in bearings: an infinite or overflowing pixel has no ray)
            return d
        b = self.bearings(cam, uv)
        R = self.R.take(cam, axis=0)
        return b[:, 0, None] * R[:, :, 0] + b[:, 1, None] * R[:, :, 1] + b[:, 2, None] * R[:, :, 2]

    def project_jacobian(
        self, cam: np.ndarray, points_world: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (M, 2) of world points seen by cameras ``cam`` and ``d uv / d X_world`` (M, 2, 3).

        As :meth:`Camera.project_jacobian`'s ``uv`` and ``J_point`` row by row; NaN
        where undefined. Raises nothing: shapes are not checked (a hot path; the
        callers validate their input once).
        """
        # (As Camera._project: an overflow is an infinite or NaN pixel, without a warning.)
        with np.errstate(over="ignore", invalid="ignore"):
            return self._project_jacobian(cam, points_world)

    def _project_jacobian(
        self, cam: np.ndarray, points_world: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        cam = np.asarray(cam, np.int64)
        M = cam.shape[0]
        R = self.R[cam]
        d = points_world - self.C[cam]
        d0, d1, d2 = d[:, 0, None], d[:, 1, None], d[:, 2, None]
        Xc = d0 * R[:, 0] + d1 * R[:, 1] + d2 * R[:, 2]  # (X - C) @ R per row
        uv = np.empty((M, 2))
        J = np.empty((M, 2, 3))
        rows = self._pinhole_rows(cam)
        c = cam[rows]
        X, Y, Z = Xc[rows, 0], Xc[rows, 1], Xc[rows, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            valid = Z > 0
            iz = 1.0 / np.where(valid, Z, 1.0)
            x, y = X * iz, Y * iz
            if self.distorted:
                xd, yd, Jn = _pinhole_distort(self.radial8[:, c], x, y, True, self.rational)
                j00, j01, j11 = Jn
                a, b, cc = j00 * iz, j01 * iz, j11 * iz
            else:
                xd, yd = x, y
                a, b, cc = iz, 0.0 * iz, iz
            fx, fy = self.fx[c], self.fy[c]
            jc = np.empty((6, x.shape[0]))
            np.multiply(fx, a, out=jc[0])
            np.multiply(fx, b, out=jc[1])
            np.multiply(fx, -(a * x + b * y), out=jc[2])
            np.multiply(fy, b, out=jc[3])
            np.multiply(fy, cc, out=jc[4])
            np.multiply(fy, -(b * x + cc * y), out=jc[5])
            if self.any_skew:
                sk = self.skew[c]
                jc[0] += sk * b
                jc[1] += sk * cc
                jc[2] += sk * -(b * x + cc * y)
        u = fx * xd + self.cx[c]
        if self.any_skew:
            u += self.skew[c] * yd
        v = fy * yd + self.cy[c]
        Rp = R[rows]
        # J_world = J_cam @ R^T: row i of J_world is sum_j J_cam[i, j] R[:, j].
        Jw0 = (
            jc[0, :, None] * Rp[:, :, 0]
            + jc[1, :, None] * Rp[:, :, 1]
            + jc[2, :, None] * Rp[:, :, 2]
        )
        Jw1 = (
            jc[3, :, None] * Rp[:, :, 0]
            + jc[4, :, None] * Rp[:, :, 1]
            + jc[5, :, None] * Rp[:, :, 2]
        )
        if self.any_fisheye:
            uv[rows, 0], uv[rows, 1] = u, v
            J[rows, 0], J[rows, 1] = Jw0, Jw1
        else:
            uv[:, 0], uv[:, 1] = u, v
            J[:, 0], J[:, 1] = Jw0, Jw1
        if not valid.all():
            bad = np.arange(M)[rows][~valid]
            uv[bad] = np.nan
            J[bad] = np.nan
        if self.any_fisheye:
            for k in np.unique(cam[self.fisheye[cam]]):
                sel = np.flatnonzero(cam == k)
                uv_k, J_k = self.cameras[k].project_camera_jacobian(Xc[sel])
                uv[sel] = uv_k
                J[sel] = (J_k.reshape(-1, 3) @ self.R[k].T).reshape(-1, 2, 3)
        return uv, J


class PinholeProjector:
    """:meth:`CameraBank.project_jacobian` for a fixed list of sightings of a linear bank.

    Built once for sightings ``cam`` of distortion-free pinhole cameras (a bank
    with ``linear``) and then called at many points, as an iterative solver
    does: the per-sighting constants (``K R^T`` and the centre) are gathered
    once, in component-major layouts whose rows are contiguous, and a call is a
    handful of NumPy operations instead of the general model's few dozen. The
    results equal :meth:`CameraBank.project_jacobian`'s to rounding (the
    homogeneous form sums the same terms in another order).
    """

    def __init__(self, bank: CameraBank, cam: np.ndarray) -> None:
        """Raises CameraError if ``bank`` has distorted or fisheye cameras."""
        if not bank.linear:
            raise CameraError("pinhole projector: the bank has distorted or fisheye cameras")
        cam = np.asarray(cam, np.int64)
        self.size = int(cam.shape[0])
        self._A = bank._KRt_cm.take(cam, axis=2)  # (3, 3, L), contiguous
        self._C = bank._C_cm.take(cam, axis=1)  # (3, L)

    def project_jacobian(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (L, 2) of the sightings at world points (L, 3) and ``d uv / d X`` (L, 2, 3).

        NaN where a point is not in front of its camera. Both are transposed views
        of one component-major array (see :meth:`residuals_jacobian`).
        """
        out = self.residuals_jacobian(points_world)
        return out[:, 3].T, out[:, :3].transpose(2, 0, 1)

    def residuals_jacobian(
        self, points_world: np.ndarray, observed: np.ndarray | None = None
    ) -> np.ndarray:
        """Jacobian and pixel residuals of the sightings at world points (L, 3), in one array.

        Returns (2, 4, L), contiguous: ``[a, :3, l]`` is ``d uv_a / d X`` of sighting
        ``l`` and ``[a, 3, l]`` its pixel ``uv_a`` minus ``observed[a, l]`` ((2, L); the
        pixel itself when None); NaN where a point is not in front of its camera.
        Component-major rows are what products over sightings are fastest on, and
        one array lets a solver keep or replace a sighting's values in one call.
        """
        A = self._A
        h = np.einsum("ijl,jl->il", A, points_world.T - self._C)
        out = np.empty((2, 4, self.size))
        front = h[2] > 0
        every = front.all()
        # (Points at or behind a camera's plane divide by zero; the usual call has none
        # and skips the error-state switch.)
        with contextlib.nullcontext() if every else np.errstate(invalid="ignore", divide="ignore"):
            iz = 1.0 / h[2]
            uv = h[:2] * iz
            # d (h_a / h2) / dX = (A_a - (h_a / h2) A_2) / h2.
            np.multiply(A[:2] - uv[:, None, :] * A[2], iz, out=out[:, :3])
            if observed is None:
                out[:, 3] = uv
            else:
                np.subtract(uv, observed, out=out[:, 3])
        if not every:
            out[:, :, ~front] = np.nan
        return out


def _undistort_pinhole_rows(
    c: np.ndarray, xd: np.ndarray, yd: np.ndarray, rational: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Undistort normalised (xd, yd) of one camera (``c`` (8,)) or one camera per row (``c`` (8, M)).

    Newton on distort(x, y) = (xd, yd) from (xd, yd); unconverged pixels or
    solutions past the fold of the distortion polynomial (det J <= 0) are NaN.
    ``rational``: whether any of k4..k6 is non-zero.
    """
    x, y = xd.copy(), yd.copy()
    per_row = c.ndim == 2
    # Iterate only the pixels still moving: most converge in 3-4 steps, the edges later.
    active = np.flatnonzero(np.isfinite(xd) & np.isfinite(yd))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(_NEWTON_MAX_ITER):
            if active.size == 0:
                break
            xa, ya = x[active], y[active]
            ca = c[:, active] if per_row else c
            fx_, fy_, J = _pinhole_distort(ca, xa, ya, True, rational)
            j00, j01, j11 = J
            ex, ey = fx_ - xd[active], fy_ - yd[active]
            det = j00 * j11 - j01 * j01
            sx = (j11 * ex - j01 * ey) / det
            sy = (j00 * ey - j01 * ex) / det
            xa -= sx
            ya -= sy
            x[active] = xa
            y[active] = ya
            moving = np.abs(sx) + np.abs(sy) > 1e-15 * (1 + np.abs(xa) + np.abs(ya))
            active = active[moving]
        fx_, fy_, J = _pinhole_distort(c, x, y, True, rational)
        err = np.hypot(fx_ - xd, fy_ - yd)
        det = J[0] * J[2] - J[1] * J[1]
    bad = ~(err <= 1e-10 * (1 + np.hypot(xd, yd))) | ~(det > 0)
    x[bad] = np.nan
    y[bad] = np.nan
    return x, y
