"""ROS 2 message <-> plain-data conversions, shared by the live nodes and bag replay.

Readers (``*_from_msg``) are duck-typed: they take any object with the ROS field
names, so a message deserialised by ``rosbags`` and one received by ``rclpy`` go
through the same code. Builders (``*_to_msg``) take a :class:`MessageTypes`
namespace that knows how one Python binding constructs messages:
:func:`rosbags_types` (the real ROS 2 Jazzy definitions from ``rosbags``, used by
tests, the simulator and bag writing) or :func:`rclpy_types` (the ROS message
packages, only importable on a ROS machine).

Layouts follow CONTRACTS.md: detections are ``PointCloud2`` with float32 fields
``u v area intensity``, observations ``group camera u v`` (uint32, uint32, float32,
float32), tracks ``x y z vx vy vz sigma id`` (float32 but ``id`` uint32) in frame
``map``; compressed images are PNG with the ``mono8; png compressed`` format string
that ``image_transport`` writes. Readers go by each field's datatype and offset, so
clouds of the first releases (every field float32) still read.
"""

from __future__ import annotations

import array
import importlib
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import cache, lru_cache
from typing import Any

import cv2
import numpy as np

from .errors import UserError
from .types import DetectionFrame, Detections, Observations, TrackEstimate, TrackSet


class MessageError(UserError, ValueError):
    """A message cannot be converted; the message names the message type and field."""


# An orientation we do not measure (a point target has none) is reported with
# this variance (rad^2) on the diagonal, the usual "ignore me" convention of
# robot_localization and mavros for PoseWithCovariance/TwistWithCovariance.
UNKNOWN_VARIANCE = 1.0e6

DETECTION_FIELDS = ("u", "v", "area", "intensity")
OBSERVATION_FIELDS = ("group", "camera", "u", "v")
TRACK_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "sigma", "id")

# sensor_msgs/PointField datatype constants and their NumPy scalar types.
POINTFIELD_DTYPES: dict[int, str] = {
    1: "i1",  # INT8
    2: "u1",  # UINT8
    3: "i2",  # INT16
    4: "u2",  # UINT16
    5: "i4",  # INT32
    6: "u4",  # UINT32
    7: "f4",  # FLOAT32
    8: "f8",  # FLOAT64
}
UINT32 = 6
FLOAT32 = 7

# Integer fields are exact integers: float32 holds integers exactly only up to 2**24,
# and track ids (one per tentative track, so they grow with clutter) pass that on a
# long session, after which neighbouring ids merge. uint32 because every value is
# non-negative: track ids count up from 1 (the configs use -1 for "any track"),
# groups are indices in a frame set and cameras indices in the camera list; it is
# also PCL's type for a point's ``label``. A value outside 0 .. 2**32 - 1 is refused.
OBSERVATION_DATATYPES: dict[str, int] = {"group": UINT32, "camera": UINT32}
TRACK_DATATYPES: dict[str, int] = {"id": UINT32}


# --------------------------------------------------------------------------- bindings


class MessageTypes:
    """How one ROS Python binding builds messages.

    ``new(msgtype, **fields)`` builds ``msgtype`` (``"sensor_msgs/msg/Image"``),
    filling unspecified fields with their ROS defaults; ``uint8_array``,
    ``float64_array`` and ``byte`` convert values into what that binding wants for
    ``uint8[]``, ``float64[]``/``float64[N]`` and ``byte`` fields. ``typestore``
    is the rosbags typestore (``None`` for rclpy).
    """

    def __init__(
        self,
        name: str,
        new: Callable[..., Any],
        uint8_array: Callable[[Any], Any],
        float64_array: Callable[[Any], Any],
        byte: Callable[[int], Any],
        typestore: Any = None,
        serializer: Callable[[Any], bytes | memoryview] | None = None,
    ) -> None:
        self.name = name
        self._new = new
        self.uint8_array = uint8_array
        self.float64_array = float64_array
        self.byte = byte
        self.typestore = typestore
        self._serializer = serializer

    def new(self, msgtype: str, **fields: Any) -> Any:
        """A ``msgtype`` message with ``fields`` set and every other field at its default.

        Raises :class:`MessageError` for an unknown type or field.
        """
        return self._new(msgtype, **fields)

    def serialize(self, msg: Any) -> bytes | memoryview:
        """CDR bytes of ``msg`` (as stored in a rosbag2)."""
        if self.typestore is not None:
            return self.typestore.serialize_cdr(msg, msg.__msgtype__)
        if self._serializer is None:
            raise MessageError(f"{self.name}: this binding cannot serialise messages")
        return self._serializer(msg)

    def __repr__(self) -> str:
        return f"MessageTypes({self.name})"


def _numpy_kind(base: str) -> str | None:
    return {
        "bool": "?",
        "byte": "u1",
        "char": "u1",
        "int8": "i1",
        "uint8": "u1",
        "int16": "i2",
        "uint16": "u2",
        "int32": "i4",
        "uint32": "u4",
        "int64": "i8",
        "uint64": "u8",
        "float32": "f4",
        "float64": "f8",
    }.get(base)


@lru_cache(maxsize=1)
def rosbags_types() -> MessageTypes:
    """Message construction with the ROS 2 Jazzy definitions bundled in ``rosbags``.

    Array fields take NumPy arrays (rosbags serialises ``uint8[]`` and float arrays
    from ``np.ndarray``), as its deserialiser also returns them.
    """
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)

    def default(node: tuple) -> Any:
        kind, spec = node
        if kind == 1:  # BASE: (name, string bound)
            base = spec[0]
            if base == "string" or base == "wstring":
                return ""
            if base == "bool":
                return False
            return 0.0 if base.startswith("float") else 0
        if kind == 2:  # NAME
            return new(spec)
        sub, size = spec  # ARRAY (3) fixed size, SEQUENCE (4)
        np_kind = _numpy_kind(sub[1][0]) if sub[0] == 1 else None
        if np_kind is not None:
            return np.zeros(size if kind == 3 else 0, dtype=np_kind)
        return [default(sub) for _ in range(size)] if kind == 3 else []

    def new(msgtype: str, **fields: Any) -> Any:
        try:
            cls = store.types[msgtype]
            _, fielddefs = store.fielddefs[msgtype]
        except KeyError:
            raise MessageError(f"{msgtype}: unknown message type") from None
        names = {n for n, _ in fielddefs}
        unknown = set(fields) - names
        if unknown:
            raise MessageError(f"{msgtype}: no field {sorted(unknown)[0]}")
        values = {n: fields[n] if n in fields else default(node) for n, node in fielddefs}
        return cls(**values)

    def uint8_array(data: Any) -> np.ndarray:
        if isinstance(data, np.ndarray):
            return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
        return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)

    def float64_array(values: Any) -> np.ndarray:
        return np.asarray(values, dtype=np.float64).reshape(-1).copy()

    return MessageTypes("rosbags", new, uint8_array, float64_array, int, typestore=store)


def rclpy_types() -> MessageTypes:
    """Message construction with the ROS message packages of a ROS 2 installation.

    Imports ``sensor_msgs.msg`` etc. on first use of each type. rclpy message
    classes take keyword arguments and fill defaults themselves; ``uint8[]``
    fields take ``array.array('B')`` (their fast path), ``byte`` fields a
    one-byte ``bytes``. Raises :class:`MessageError` if the packages are missing.
    """

    @cache
    def cls_of(msgtype: str) -> Any:
        package, _, name = msgtype.split("/")
        try:
            return getattr(importlib.import_module(f"{package}.msg"), name)
        except (ImportError, AttributeError) as exc:
            raise MessageError(f"{msgtype}: cannot import the ROS message class ({exc})") from exc

    def new(msgtype: str, **fields: Any) -> Any:
        return cls_of(msgtype)(**fields)

    def uint8_array(data: Any) -> array.array:
        out = array.array("B")
        out.frombytes(
            memoryview(np.ascontiguousarray(data) if isinstance(data, np.ndarray) else data).cast(
                "B"
            )
        )
        return out

    def float64_array(values: Any) -> list[float]:
        # Plain floats satisfy both the fixed-size (float64[9]) and sequence setters.
        return [float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1)]

    def serialize(msg: Any) -> bytes:
        # rclpy's own CDR serialiser, looked up on first use: the binding belongs to the
        # ROS layer, and this module must import where rclpy does not exist.
        return importlib.import_module("rclpy.serialization").serialize_message(msg)

    return MessageTypes(
        "rclpy", new, uint8_array, float64_array, lambda v: bytes([int(v)]), serializer=serialize
    )


def _bytes_of(data: Any) -> np.ndarray:
    """A uint8 view of a ``uint8[]`` field from any binding (ndarray, bytes, array.array, list)."""
    if isinstance(data, np.ndarray):
        return (
            data.reshape(-1).view(np.uint8) if data.dtype.itemsize == 1 else data.astype(np.uint8)
        )
    if isinstance(data, list | tuple):
        return np.asarray(data, dtype=np.uint8)
    return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)


# --------------------------------------------------------------------------- time


def stamp_from_msg(stamp: Any) -> float:
    """Float seconds of a ``builtin_interfaces/Time`` (or a Header, whose stamp is used).

    Exact to the nanosecond while float64 can hold it (|t| < 2**22 s, ~48 days,
    e.g. simulation time); epoch times keep float64's ~0.24 us resolution.
    """
    stamp = getattr(stamp, "stamp", stamp)
    # Integer true division is correctly rounded: the float nearest the exact time.
    return (int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)) / 1_000_000_000


def stamp_ns_from_msg(stamp: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time`` or Header (exact)."""
    stamp = getattr(stamp, "stamp", stamp)
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def seconds_to_ns(t: float) -> int:
    """Integer nanoseconds nearest to float seconds ``t`` (splitting off whole seconds first)."""
    sec = math.floor(t)
    nsec = round((t - sec) * 1e9)  # t - floor(t) is exact in float64
    return int(sec) * 1_000_000_000 + int(nsec)


def stamp_to_msg(t: float, types: MessageTypes) -> Any:
    """``builtin_interfaces/Time`` for float seconds ``t`` (nanosec in [0, 1e9)).

    Raises :class:`MessageError` for a non-finite or negative time.
    """
    if not math.isfinite(t) or t < 0:
        raise MessageError(f"builtin_interfaces/Time: stamp {t!r} is not a finite time >= 0")
    sec, nsec = divmod(seconds_to_ns(t), 1_000_000_000)
    return types.new("builtin_interfaces/msg/Time", sec=int(sec), nanosec=int(nsec))


def header_to_msg(t: float, frame_id: str, types: MessageTypes) -> Any:
    """``std_msgs/Header`` with stamp ``t`` (s) and ``frame_id``. Raises :class:`MessageError`
    for a negative or non-finite stamp."""
    return types.new("std_msgs/msg/Header", stamp=stamp_to_msg(t, types), frame_id=str(frame_id))


# --------------------------------------------------------------------------- images

_MONO = {
    "mono8": (np.uint8, 1),
    "8uc1": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "16uc1": (np.uint16, 1),
}
_COLOUR = {
    "bgr8": (np.uint8, 3, cv2.COLOR_BGR2GRAY),
    "rgb8": (np.uint8, 3, cv2.COLOR_RGB2GRAY),
    "bgra8": (np.uint8, 4, cv2.COLOR_BGRA2GRAY),
    "rgba8": (np.uint8, 4, cv2.COLOR_RGBA2GRAY),
    "8uc3": (np.uint8, 3, cv2.COLOR_BGR2GRAY),
    "bgr16": (np.uint16, 3, cv2.COLOR_BGR2GRAY),
    "rgb16": (np.uint16, 3, cv2.COLOR_RGB2GRAY),
    "16uc3": (np.uint16, 3, cv2.COLOR_BGR2GRAY),
    "bayer_rggb8": (np.uint8, 1, cv2.COLOR_BayerRG2GRAY),
    "bayer_bggr8": (np.uint8, 1, cv2.COLOR_BayerBG2GRAY),
    "bayer_gbrg8": (np.uint8, 1, cv2.COLOR_BayerGB2GRAY),
    "bayer_grbg8": (np.uint8, 1, cv2.COLOR_BayerGR2GRAY),
}


def image_from_msg(msg: Any) -> np.ndarray:
    """The grey image (H, W) uint8 or uint16 of a ``sensor_msgs/Image`` or ``CompressedImage``.

    Image: mono8/mono16 (either byte order, padded rows via ``step``); colour and
    Bayer encodings are converted to grey. CompressedImage: PNG/JPEG/TIFF of 8- or
    16-bit unsigned pixels, plus ``compressedDepth`` PNG (its 12-byte header is
    skipped). A mono8 Image with unpadded rows comes back as a (read-only) view of
    the message's buffer, with no copy. Raises :class:`MessageError` naming the
    encoding or the inconsistent field, also for an image with no pixels and for
    compressed data OpenCV refuses (corrupt, or larger than its pixel limit).
    """
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):
        return _compressed_from_msg(msg)
    encoding = str(msg.encoding)
    key = encoding.lower()
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if key in _MONO:
        dtype, channels = _MONO[key]
        code = None
    elif key in _COLOUR:
        dtype, channels, code = _COLOUR[key]
    else:
        raise MessageError(
            f"sensor_msgs/Image: unsupported encoding {encoding!r} "
            f"(supported: {', '.join(sorted(set(_MONO) | set(_COLOUR)))})"
        )
    if height <= 0 or width <= 0:
        raise MessageError(f"sensor_msgs/Image: height x width {height}x{width} has no pixels")
    itemsize = np.dtype(dtype).itemsize
    row = width * channels * itemsize
    data = _bytes_of(msg.data)
    if step < row:
        raise MessageError(
            f"sensor_msgs/Image: step {step} is smaller than width*bytes per pixel = {row}"
        )
    if data.size < step * height:
        raise MessageError(
            f"sensor_msgs/Image: data has {data.size} bytes, expected step*height = {step * height}"
        )
    rows = data[: step * height].reshape(height, step)[:, :row]
    if itemsize > 1:
        order = ">" if msg.is_bigendian else "<"
        img = (
            np.ascontiguousarray(rows)
            .view(np.dtype(dtype).newbyteorder(order))
            .astype(dtype, copy=False)
        )
    else:
        img = rows
    img = img.reshape(height, width, channels) if channels > 1 else img.reshape(height, width)
    if code is not None:
        img = cv2.cvtColor(np.ascontiguousarray(img), code)
    return np.ascontiguousarray(img, dtype=dtype)


def _compressed_from_msg(msg: Any) -> np.ndarray:
    fmt = str(msg.format)
    buf = _bytes_of(msg.data)
    if "compresseddepth" in fmt.lower():
        # compressed_depth_image_transport prefixes a ConfigHeader (enum + 2 floats).
        buf = buf[12:]
    if buf.size == 0:
        raise MessageError(f"sensor_msgs/CompressedImage ({fmt!r}): empty data")
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # e.g. a header claiming more pixels than OpenCV's limit
        raise MessageError(
            f"sensor_msgs/CompressedImage ({fmt!r}): data does not decode as an image "
            f"({_cv_reason(exc)})"
        ) from None
    if img is None:
        raise MessageError(
            f"sensor_msgs/CompressedImage ({fmt!r}): data does not decode as an image"
        )
    # Before any colour conversion: cvtColor itself refuses signed and float pixels.
    if img.dtype not in (np.uint8, np.uint16):
        raise MessageError(
            f"sensor_msgs/CompressedImage ({fmt!r}): unsupported pixel type {img.dtype}"
        )
    if img.ndim == 3:
        if img.shape[2] not in (3, 4):
            raise MessageError(
                f"sensor_msgs/CompressedImage ({fmt!r}): unsupported channel count {img.shape[2]}"
            )
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return img


def _cv_reason(exc: Exception) -> str:
    # cv2.error text is "OpenCV(x) file:line: error: (-215:...) what in function 'f'".
    text = str(exc).strip().splitlines()
    return text[0].split(" error: ")[-1] if text else type(exc).__name__


def _check_mono(img: np.ndarray, what: str) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16) or img.size == 0:
        # No pixels: what image_from_msg refuses, and cv2.imencode asserts on.
        raise MessageError(
            f"{what}: expected a (H, W) uint8 or uint16 image with pixels, "
            f"got {img.shape} {img.dtype}"
        )
    return img


def image_to_msg(img: np.ndarray, stamp: float, frame_id: str, types: MessageTypes) -> Any:
    """``sensor_msgs/Image`` (mono8 or mono16, little-endian, unpadded) of a grey image.

    Raises :class:`MessageError` for anything but a non-empty (H, W) uint8/uint16 array.
    """
    img = _check_mono(img, "sensor_msgs/Image")
    h, w = img.shape
    mono16 = img.dtype == np.uint16
    data = np.ascontiguousarray(img.astype("<u2") if mono16 else img)
    return types.new(
        "sensor_msgs/msg/Image",
        header=header_to_msg(stamp, frame_id, types),
        height=int(h),
        width=int(w),
        encoding="mono16" if mono16 else "mono8",
        is_bigendian=0,
        step=int(w * (2 if mono16 else 1)),
        data=types.uint8_array(data),
    )


# PNG settings for dark, sparse frames (NIR): no row filter and run-length deflate
# are both smaller and 3-5x faster to encode than libpng's default adaptive filters
# on mostly-zero images; decoding is ordinary PNG. The filter flag only exists from
# OpenCV 4.11 on (Jazzy's python3-opencv is 4.6): older builds get the RLE strategy
# alone, still a valid and smaller PNG.
PNG_SPARSE = (cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE) + (
    (cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE)
    if hasattr(cv2, "IMWRITE_PNG_FILTER")
    else ()
)


def compressed_image_to_msg(
    img: np.ndarray,
    stamp: float,
    frame_id: str,
    types: MessageTypes,
    png_level: int = 3,
    png_params: Sequence[int] = (),
) -> Any:
    """``sensor_msgs/CompressedImage`` PNG of a grey image, format ``mono8; png compressed``.

    ``png_level`` is zlib's 0-9 (what ``image_transport``'s ``png_level`` sets);
    ``png_params``: further ``cv2.IMWRITE_PNG_*`` pairs (e.g. :data:`PNG_SPARSE`).
    Raises :class:`MessageError` for anything but a non-empty (H, W) uint8/uint16
    array, or ``png_params`` OpenCV refuses.
    """
    img = _check_mono(img, "sensor_msgs/CompressedImage")
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(png_level), *map(int, png_params)]
    try:
        ok, buf = cv2.imencode(".png", img, params)
    except cv2.error as exc:  # e.g. an odd number of png_params (not key/value pairs)
        raise MessageError(
            f"sensor_msgs/CompressedImage: PNG encoding failed ({_cv_reason(exc)})"
        ) from None
    if not ok:
        raise MessageError("sensor_msgs/CompressedImage: PNG encoding failed")
    encoding = "mono16" if img.dtype == np.uint16 else "mono8"
    return types.new(
        "sensor_msgs/msg/CompressedImage",
        header=header_to_msg(stamp, frame_id, types),
        format=f"{encoding}; png compressed",
        data=types.uint8_array(buf),
    )


# --------------------------------------------------------------------------- camera info

_D_LENGTH = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
_MODEL_ALIASES = {
    "fisheye": "equidistant",
    "equidistant": "equidistant",
    "plumb_bob": "plumb_bob",
    "rational_polynomial": "rational_polynomial",
}


def camera_info_to_msg(intr: Any, stamp: float, frame_id: str, types: MessageTypes) -> Any:
    """``sensor_msgs/CameraInfo`` of a :class:`~uav_camera_array.camera.Intrinsics`.

    ``r`` is identity and ``p`` is ``[K | 0]`` (a monocular, unrectified camera),
    as ``camera_calibration`` writes for one camera.
    """
    K = np.asarray(intr.K, dtype=np.float64).reshape(3, 3)
    P = np.zeros((3, 4))
    P[:, :3] = K
    return types.new(
        "sensor_msgs/msg/CameraInfo",
        header=header_to_msg(stamp, frame_id, types),
        height=int(intr.height),
        width=int(intr.width),
        distortion_model=str(intr.model),
        d=types.float64_array(np.asarray(intr.D, dtype=np.float64)),
        k=types.float64_array(K),
        r=types.float64_array(np.eye(3)),
        p=types.float64_array(P),
    )


def camera_info_from_msg(msg: Any, name: str = "") -> Any:
    """:class:`~uav_camera_array.camera.Intrinsics` of a ``sensor_msgs/CameraInfo``.

    ``distortion_model`` may be ``plumb_bob``, ``rational_polynomial``,
    ``equidistant`` (or OpenCV's ``fisheye``); ``d`` shorter than the model needs is
    zero-padded, longer is accepted only if the extra terms are zero. Raises
    :class:`MessageError` naming the field for an uncalibrated (all-zero ``k``),
    unknown or inconsistent message.
    """
    from .camera import Intrinsics

    model_name = str(msg.distortion_model)
    model = _MODEL_ALIASES.get(model_name.lower())
    if model is None:
        raise MessageError(
            f"sensor_msgs/CameraInfo: distortion_model {model_name!r} is not one of "
            "plumb_bob, rational_polynomial, equidistant"
        )
    K = np.asarray(list(msg.k), dtype=np.float64)
    if K.size != 9:
        raise MessageError(f"sensor_msgs/CameraInfo: k: expected 9 numbers, got {K.size}")
    K = K.reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise MessageError(
            "sensor_msgs/CameraInfo: k: focal lengths are not positive (uncalibrated camera?)"
        )
    D = np.asarray(list(msg.d), dtype=np.float64)
    n = _D_LENGTH[model]
    if D.size < n:
        D = np.concatenate([D, np.zeros(n - D.size)])
    elif D.size > n:
        if np.any(D[n:] != 0):
            raise MessageError(
                f"sensor_msgs/CameraInfo: d: {model} takes {n} coefficients, got {D.size} with non-zero extras"
            )
        D = D[:n]
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise MessageError(
            f"sensor_msgs/CameraInfo: width/height {width}x{height} must be positive"
        )
    try:
        return Intrinsics(width=width, height=height, K=K, model=model, D=D, name=name)
    except ValueError as exc:  # CameraError: a K or D the camera model rejects
        raise MessageError(f"sensor_msgs/CameraInfo: {exc}") from exc


# --------------------------------------------------------------------------- point clouds


def _does_not_fit(what: str, name: str, value: Any, kind: str) -> MessageError:
    info = np.iinfo(kind)
    return MessageError(
        f"{what}: field {name}: {value} does not fit {np.dtype(kind).name} ({info.min} .. {info.max})"
    )


def _int64_column(values: Sequence[int], name: str, kind: str, what: str) -> np.ndarray:
    """Python ints (track ids) as int64; one beyond int64 is refused as not fitting ``kind``.

    (The range of ``kind`` itself is checked where the field is packed.)
    """
    try:
        return np.array(values, dtype=np.int64)
    except OverflowError:
        info = np.iinfo(kind)
        value = next(int(v) for v in values if not info.min <= int(v) <= info.max)
        raise _does_not_fit(what, name, value, kind) from None


def _integer_column(values: Any, kind: str, name: str, what: str) -> np.ndarray:
    """``values`` as exact integers of NumPy ``kind``; refuses what would round or wrap."""
    col = np.asarray(values).reshape(-1)
    info = np.iinfo(kind)
    if col.size == 0:
        return col.astype(kind)
    if col.dtype.kind in "iub":
        bad = (col < info.min) | (col > info.max)
    elif col.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(col) | (col != np.rint(col)) | (col < info.min) | (col > info.max)
    else:
        raise MessageError(f"{what}: field {name}: {col.dtype} values are not integers")
    if bad.any():
        value = col[np.flatnonzero(bad)[0]]
        raise _does_not_fit(what, name, int(value) if col.dtype.kind in "iub" else value, kind)
    return col.astype(kind)


def pointcloud_to_msg(
    stamp: float,
    frame_id: str,
    columns: Mapping[str, np.ndarray],
    types: MessageTypes,
    datatypes: Mapping[str, int] | None = None,
    what: str = "sensor_msgs/PointCloud2",
) -> Any:
    """An unordered ``sensor_msgs/PointCloud2`` (height 1) with one field per column.

    A column's field has the PointField datatype ``datatypes[name]`` (FLOAT32 for a
    column not named there). Fields are packed in the given order without padding,
    little-endian, ``point_step`` the sum of their sizes; ``is_dense`` is true when no
    value is NaN. Integer fields take only values they hold exactly. Raises
    :class:`MessageError` (naming ``what`` and the field) if the columns differ in
    length, a datatype is unknown or an integer value does not fit its field.
    """
    datatypes = datatypes or {}
    names = list(columns)
    n = int(np.asarray(columns[names[0]]).shape[0]) if names else 0
    kinds, offsets, step = [], [], 0
    for name in names:
        datatype = int(datatypes.get(name, FLOAT32))
        kind = POINTFIELD_DTYPES.get(datatype)
        if kind is None:
            raise MessageError(f"{what}: field {name}: unknown PointField datatype {datatype}")
        kinds.append(kind)
        offsets.append(step)
        step += np.dtype(kind).itemsize
    table = np.zeros(
        n,
        dtype=np.dtype(
            {
                "names": names,
                "formats": ["<" + k for k in kinds],
                "offsets": offsets,
                "itemsize": step,
            }
        ),
    )
    dense = True
    for name, kind in zip(names, kinds):
        col = np.asarray(columns[name]).reshape(-1)
        if col.shape[0] != n:
            raise MessageError(f"{what}: column {name} has {col.shape[0]} values, expected {n}")
        if kind[0] == "f":
            col = col.astype(np.float64)
            dense = dense and bool(np.isfinite(col).all())
        else:
            col = _integer_column(col, kind, name, what)
        table[name] = col
    fields = [
        types.new(
            "sensor_msgs/msg/PointField",
            name=name,
            offset=int(offset),
            datatype=int(datatypes.get(name, FLOAT32)),
            count=1,
        )
        for name, offset in zip(names, offsets)
    ]
    return types.new(
        "sensor_msgs/msg/PointCloud2",
        header=header_to_msg(stamp, frame_id, types),
        height=1,
        width=int(n),
        fields=fields,
        is_bigendian=False,
        point_step=int(step),
        row_step=int(step * n),
        data=types.uint8_array(table.view(np.uint8)),
        is_dense=dense,
    )


def pointcloud_columns(
    msg: Any, names: Sequence[str], what: str = "sensor_msgs/PointCloud2"
) -> dict[str, np.ndarray]:
    """Float64 columns ``names`` of a ``PointCloud2``, honouring its field offsets and datatypes.

    Float64 holds every integer of the PointField integer types (at most 32 bits)
    exactly, so a uint32 id reads back unchanged, as does one of an old all-float32
    cloud. Padding, extra fields, any field order, either byte order and padded rows
    (``row_step > width * point_step``) are all read correctly. Raises
    :class:`MessageError` naming the missing field or the inconsistent size.
    """
    fields = {str(f.name): f for f in msg.fields}
    missing = [n for n in names if n not in fields]
    if missing:
        raise MessageError(
            f"{what}: no field {missing[0]!r} (has: {', '.join(fields) or 'none'}; expected {' '.join(names)})"
        )
    order = ">" if msg.is_bigendian else "<"
    step = int(msg.point_step)
    formats, offsets = [], []
    for n in names:
        f = fields[n]
        kind = POINTFIELD_DTYPES.get(int(f.datatype))
        if kind is None:
            raise MessageError(f"{what}: field {n!r} has unknown datatype {int(f.datatype)}")
        count = max(int(f.count), 1)
        formats.append((order + kind, (count,)) if count > 1 else order + kind)
        offsets.append(int(f.offset))
        if int(f.offset) + np.dtype(order + kind).itemsize * count > step:
            raise MessageError(
                f"{what}: field {n!r} at offset {int(f.offset)} does not fit point_step {step}"
            )
    height, width = int(msg.height), int(msg.width)
    n_points = height * width
    data = _bytes_of(msg.data)
    if n_points == 0:
        return {n: np.zeros(0) for n in names}
    row_step = int(msg.row_step) if int(msg.row_step) else width * step
    if row_step < width * step or data.size < row_step * (height - 1) + width * step:
        raise MessageError(
            f"{what}: data has {data.size} bytes, too few for {height}x{width} points of "
            f"point_step {step}, row_step {row_step}"
        )
    # Only now that the data holds the points: NumPy cannot even describe a point
    # of more than 2**31 - 1 bytes (a corrupt point_step), and need not.
    dtype = np.dtype(
        {"names": list(names), "formats": formats, "offsets": offsets, "itemsize": step}
    )
    if row_step == width * step:
        packed = data[: n_points * step]
    else:
        rows = np.lib.stride_tricks.as_strided(
            data, shape=(height, width * step), strides=(row_step, 1)
        )
        packed = np.ascontiguousarray(rows).reshape(-1)
    table = np.ascontiguousarray(packed).view(dtype)
    out = {}
    for n in names:
        col = table[n]
        out[n] = (col[:, 0] if col.ndim > 1 else col).astype(np.float64)
    return out


# Integer columns (ids, indices) are uint32 fields, but an old cloud (every field
# float32) or a foreign one may carry them as floats of any size: beyond this they are
# no int64.
_INT_LIMIT = 2.0**63


def _good_rows(cols: Mapping[str, np.ndarray], integers: Sequence[str] = ()) -> np.ndarray:
    """Rows whose every column is finite and whose ``integers`` columns fit an int64.

    A corrupt value (NaN, inf) in any column makes the whole row unusable; dropping
    it keeps the rest of the message and every later stage free of NaN.
    """
    values = list(cols.values())
    keep = np.ones(values[0].shape[0] if values else 0, dtype=bool)
    for col in values:
        keep &= np.isfinite(col)
    for name in integers:
        keep &= np.abs(np.where(keep, cols[name], 0.0)) < _INT_LIMIT
    return keep


def detections_to_msg(frame: DetectionFrame, frame_id: str, types: MessageTypes) -> Any:
    """``/<camera>/detections``: PointCloud2 float32 ``u v area intensity``, stamp = exposure time."""
    d = frame.detections
    cols = {"u": d.uv[:, 0], "v": d.uv[:, 1], "area": d.area, "intensity": d.intensity}
    return pointcloud_to_msg(frame.stamp, frame_id, cols, types)


def detections_from_msg(msg: Any, camera: str) -> DetectionFrame:
    """:class:`DetectionFrame` of camera ``camera`` from a detections PointCloud2.

    ``u v`` are required; ``area`` defaults to 1 and ``intensity`` to 0 if absent.
    Rows with a non-finite value in any of these fields are dropped. Raises
    :class:`MessageError`.
    """
    what = f"/{camera}/detections"
    have = {str(f.name) for f in msg.fields}
    names = [n for n in DETECTION_FIELDS if n in have or n in ("u", "v")]
    cols = pointcloud_columns(msg, names, what)
    n = cols["u"].shape[0]
    area = cols.get("area", np.ones(n))
    inten = cols.get("intensity", np.zeros(n))
    uv = np.column_stack([cols["u"], cols["v"]])
    keep = _good_rows({"u": cols["u"], "v": cols["v"], "area": area, "intensity": inten})
    return DetectionFrame(
        camera, stamp_from_msg(msg.header), Detections(uv[keep], area[keep], inten[keep])
    )


def observations_to_msg(obs: Observations, types: MessageTypes, frame_id: str = "map") -> Any:
    """``/uav/observations``: PointCloud2 ``group camera u v`` at the frame set's stamp.

    ``group`` and ``camera`` are uint32 fields, ``u v`` float32. Raises
    :class:`MessageError` for a group or camera outside 0 .. 2**32 - 1.
    """
    cols = {"group": obs.group, "camera": obs.camera, "u": obs.uv[:, 0], "v": obs.uv[:, 1]}
    return pointcloud_to_msg(
        obs.stamp, frame_id, cols, types, OBSERVATION_DATATYPES, "/uav/observations"
    )


def observations_from_msg(msg: Any) -> Observations:
    """:class:`Observations` from a ``/uav/observations`` PointCloud2. Raises :class:`MessageError`.

    Rows with a non-finite value, or a ``group``/``camera`` beyond int64, are dropped.
    """
    cols = pointcloud_columns(msg, OBSERVATION_FIELDS, "/uav/observations")
    keep = _good_rows(cols, ("group", "camera"))
    cols = {n: c[keep] for n, c in cols.items()}
    uv = np.column_stack([cols["u"], cols["v"]])
    return Observations(
        stamp_from_msg(msg.header),
        np.rint(cols["group"]).astype(np.int64),
        np.rint(cols["camera"]).astype(np.int64),
        uv,
    )


def tracks_to_msg(
    tracks: TrackSet, types: MessageTypes, frame_id: str = "map", include_tentative: bool = False
) -> Any:
    """``/uav/tracks``: PointCloud2 ``x y z vx vy vz sigma id`` (confirmed tracks unless asked).

    The state and ``sigma`` are float32 fields, ``id`` a uint32 one (exact for every
    id). Also the ``/ground_truth/tracks`` layout. Raises :class:`MessageError` for
    an id outside 0 .. 2**32 - 1.
    """
    rows = [t for t in tracks.tracks if t.confirmed or include_tentative]
    pos = np.array([t.position for t in rows]).reshape(-1, 3)
    vel = np.array([t.velocity for t in rows]).reshape(-1, 3)
    cols = {
        "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
        "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2],
        "sigma": np.array([t.sigma for t in rows]),
        "id": _int64_column([t.track_id for t in rows], "id", "uint32", "tracks PointCloud2"),
    }  # fmt: skip
    return pointcloud_to_msg(
        tracks.stamp, frame_id, cols, types, TRACK_DATATYPES, "tracks PointCloud2"
    )


def tracks_from_msg(msg: Any, topic: str = "/uav/tracks") -> TrackSet:
    """:class:`TrackSet` from a tracks PointCloud2; covariance rebuilt isotropic from ``sigma``.

    Velocity columns and ``sigma`` default to 0 when absent (e.g. bare ground truth).
    Rows with a non-finite value, or an ``id`` beyond int64, are dropped. Raises
    :class:`MessageError` naming ``topic`` and the missing field.
    """
    have = {str(f.name) for f in msg.fields}
    names = [n for n in TRACK_FIELDS if n in have or n in ("x", "y", "z", "id")]
    cols = pointcloud_columns(msg, names, topic)
    keep = _good_rows(cols, ("id",))
    cols = {n: c[keep] for n, c in cols.items()}
    stamp = stamp_from_msg(msg.header)
    n = cols["x"].shape[0]
    zeros = np.zeros(n)
    sigma = cols.get("sigma", zeros)
    out = []
    for i in range(n):  # one TrackEstimate per track (a handful), not a hot loop
        cov = np.zeros((6, 6))
        cov[:3, :3] = np.eye(3) * float(sigma[i]) ** 2
        out.append(
            TrackEstimate(
                stamp,
                int(round(cols["id"][i])),
                (cols["x"][i], cols["y"][i], cols["z"][i]),
                (cols.get("vx", zeros)[i], cols.get("vy", zeros)[i], cols.get("vz", zeros)[i]),
                cov,
            )
        )
    return TrackSet(stamp, tuple(out))


# --------------------------------------------------------------------------- poses


def _point(
    p: Sequence[float], types: MessageTypes, msgtype: str = "geometry_msgs/msg/Point"
) -> Any:
    return types.new(msgtype, x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _quaternion(q_xyzw: Sequence[float], types: MessageTypes) -> Any:
    return types.new(
        "geometry_msgs/msg/Quaternion",
        x=float(q_xyzw[0]),
        y=float(q_xyzw[1]),
        z=float(q_xyzw[2]),
        w=float(q_xyzw[3]),
    )


def _pose(track: TrackEstimate, types: MessageTypes) -> Any:
    # A point target has no measured attitude: identity orientation, flagged unknown
    # through the covariance where the message has one.
    return types.new(
        "geometry_msgs/msg/Pose",
        position=_point(track.position, types),
        orientation=_quaternion((0, 0, 0, 1), types),
    )


def _cov6(block: np.ndarray) -> np.ndarray:
    """6x6 row-major covariance of (x, y, z, rot x, rot y, rot z) from a 3x3 linear block."""
    cov = np.zeros((6, 6))
    cov[:3, :3] = 0.5 * (block + block.T)
    cov[3:, 3:] = np.eye(3) * UNKNOWN_VARIANCE
    return cov.reshape(-1)


def pose_to_msg(track: TrackEstimate, types: MessageTypes, frame_id: str = "map") -> Any:
    """``geometry_msgs/PoseStamped`` of a track (identity orientation: attitude is not measured)."""
    return types.new(
        "geometry_msgs/msg/PoseStamped",
        header=header_to_msg(track.stamp, frame_id, types),
        pose=_pose(track, types),
    )


def pose_cov_to_msg(track: TrackEstimate, types: MessageTypes, frame_id: str = "map") -> Any:
    """``geometry_msgs/PoseWithCovarianceStamped``: position block from the track, orientation unknown.

    The 6x6 row-major covariance holds the track's 3x3 position covariance and
    :data:`UNKNOWN_VARIANCE` on the rotation diagonal.
    """
    pwc = types.new(
        "geometry_msgs/msg/PoseWithCovariance",
        pose=_pose(track, types),
        covariance=types.float64_array(_cov6(track.covariance[:3, :3])),
    )
    return types.new(
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        header=header_to_msg(track.stamp, frame_id, types),
        pose=pwc,
    )


def odometry_to_msg(
    track: TrackEstimate,
    types: MessageTypes,
    frame_id: str = "map",
    child_frame_id: str = "base_link",
) -> Any:
    """``nav_msgs/Odometry``: pose and twist with covariances (angular parts unknown).

    The twist belongs in ``child_frame_id``; the reported orientation is identity, so
    that frame's axes are the world's and the world-frame velocity is stored as is.
    """
    pwc = types.new(
        "geometry_msgs/msg/PoseWithCovariance",
        pose=_pose(track, types),
        covariance=types.float64_array(_cov6(track.covariance[:3, :3])),
    )
    twist = types.new(
        "geometry_msgs/msg/Twist",
        linear=_point(track.velocity, types, "geometry_msgs/msg/Vector3"),
        angular=_point((0, 0, 0), types, "geometry_msgs/msg/Vector3"),
    )
    twc = types.new(
        "geometry_msgs/msg/TwistWithCovariance",
        twist=twist,
        covariance=types.float64_array(_cov6(track.covariance[3:, 3:])),
    )
    return types.new(
        "nav_msgs/msg/Odometry",
        header=header_to_msg(track.stamp, frame_id, types),
        child_frame_id=str(child_frame_id),
        pose=pwc,
        twist=twc,
    )


def odometry_from_msg(msg: Any, track_id: int = 0) -> TrackEstimate:
    """:class:`TrackEstimate` of a ``nav_msgs/Odometry`` (position/velocity blocks of its covariances).

    Raises :class:`MessageError` if a covariance does not have 36 entries.
    """
    pcov = np.asarray(list(msg.pose.covariance), dtype=np.float64)
    tcov = np.asarray(list(msg.twist.covariance), dtype=np.float64)
    if pcov.size != 36 or tcov.size != 36:
        raise MessageError("nav_msgs/Odometry: pose/twist covariance: expected 36 numbers")
    cov = np.zeros((6, 6))
    cov[:3, :3] = pcov.reshape(6, 6)[:3, :3]
    cov[3:, 3:] = tcov.reshape(6, 6)[:3, :3]
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    return TrackEstimate(
        stamp_from_msg(msg.header), int(track_id), (p.x, p.y, p.z), (v.x, v.y, v.z), cov
    )


# --------------------------------------------------------------------------- markers


def _track_colour(track_id: int, types: MessageTypes, alpha: float = 0.9) -> Any:
    # Golden-angle hue steps keep neighbouring ids visually distinct.
    hue = (track_id * 0.618033988749895) % 1.0
    rgb = (
        cv2.cvtColor(np.array([[[hue * 179.0, 220.0, 255.0]]], np.uint8), cv2.COLOR_HSV2RGB)[0, 0]
        / 255.0
    )
    return types.new(
        "std_msgs/msg/ColorRGBA", r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha)
    )


def markers_to_msg(
    tracks: TrackSet,
    types: MessageTypes,
    frame_id: str = "map",
    min_size: float = 0.5,
    arrow_seconds: float = 1.0,
) -> Any:
    """``visualization_msgs/MarkerArray`` for RViz: per track a sphere (diameter 2 sigma,
    at least ``min_size``), its id as text above it and a velocity arrow covering
    ``arrow_seconds`` of flight. The first marker is DELETEALL, so tracks that ended
    disappear instead of freezing in place.
    """
    header = header_to_msg(tracks.stamp, frame_id, types)
    ident = _quaternion((0, 0, 0, 1), types)

    def marker(ns: str, mid: int, mtype: int, **kw: Any) -> Any:
        return types.new(
            "visualization_msgs/msg/Marker",
            header=header,
            ns=ns,
            id=int(mid),
            type=int(mtype),
            **kw,
        )

    out = [marker("", 0, 2, action=3)]  # DELETEALL
    for t in tracks.confirmed():
        colour = _track_colour(t.track_id, types)
        size = max(2.0 * t.sigma, min_size)
        p = t.position
        pose = types.new("geometry_msgs/msg/Pose", position=_point(p, types), orientation=ident)
        vec = lambda x, y, z: _point((x, y, z), types, "geometry_msgs/msg/Vector3")  # noqa: E731
        out.append(
            marker(
                "tracks",
                t.track_id,
                2,
                action=0,
                pose=pose,
                scale=vec(size, size, size),
                color=colour,
            )
        )
        text_pose = types.new(
            "geometry_msgs/msg/Pose",
            position=_point((p[0], p[1], p[2] + size), types),
            orientation=ident,
        )
        out.append(
            marker("track_ids", t.track_id, 9, action=0, pose=text_pose, scale=vec(0, 0, max(min_size, 0.5)),
                   color=types.new("std_msgs/msg/ColorRGBA", r=1.0, g=1.0, b=1.0, a=1.0), text=f"{t.track_id}")
        )  # fmt: skip
        tip = p + t.velocity * arrow_seconds
        out.append(
            marker("velocity", t.track_id, 0, action=0, scale=vec(0.1 * size, 0.2 * size, 0.3 * size),
                   color=colour, points=[_point(p, types), _point(tip, types)],
                   pose=types.new("geometry_msgs/msg/Pose", orientation=ident))
        )  # fmt: skip
    return types.new("visualization_msgs/msg/MarkerArray", markers=out)


# --------------------------------------------------------------------------- diagnostics

_LEVELS = {"OK": 0, "WARN": 1, "ERROR": 2, "STALE": 3}


def _level(value: Any, name: str) -> int:
    if isinstance(value, bytes | bytearray):  # rclpy's ``byte`` fields
        if len(value) != 1:
            raise MessageError(f"diagnostic status {name!r}: level {value!r} is not one byte")
        value = value[0]
    if isinstance(value, str):
        key = value.upper()
        if key not in _LEVELS:
            raise MessageError(
                f"diagnostic status {name!r}: level {value!r} is not one of OK, WARN, ERROR, STALE"
            )
        return _LEVELS[key]
    level = int(value)
    if level not in range(4):
        raise MessageError(f"diagnostic status {name!r}: level {level} is not 0..3")
    return level


def diagnostics_to_msg(
    statuses: Iterable[Mapping[str, Any]], stamp: float, types: MessageTypes
) -> Any:
    """``diagnostic_msgs/DiagnosticArray`` from plain dicts.

    Each status: ``name`` (required), ``level`` (``"OK"|"WARN"|"ERROR"|"STALE"`` or
    0..3, default OK), ``message``, ``hardware_id``, ``values`` (mapping; values
    are formatted with ``str``, floats with 6 significant digits). Raises
    :class:`MessageError` for a missing name or bad level.
    """
    out = []
    for status in statuses:
        if "name" not in status:
            raise MessageError("diagnostic status: missing 'name'")
        name = str(status["name"])
        values = [
            types.new(
                "diagnostic_msgs/msg/KeyValue",
                key=str(k),
                value=f"{v:.6g}" if isinstance(v, float) else str(v),
            )
            for k, v in (status.get("values") or {}).items()
        ]
        out.append(
            types.new(
                "diagnostic_msgs/msg/DiagnosticStatus",
                level=types.byte(_level(status.get("level", 0), name)),
                name=name,
                message=str(status.get("message", "")),
                hardware_id=str(status.get("hardware_id", "")),
                values=values,
            )
        )
    return types.new(
        "diagnostic_msgs/msg/DiagnosticArray", header=header_to_msg(stamp, "", types), status=out
    )


def diagnostics_from_msg(msg: Any) -> list[dict[str, Any]]:
    """Plain dicts (``name level message hardware_id values``) of a ``DiagnosticArray``."""
    return [
        {
            "name": str(s.name),
            "level": _level(s.level, str(s.name)),
            "message": str(s.message),
            "hardware_id": str(s.hardware_id),
            "values": {str(kv.key): str(kv.value) for kv in s.values},
        }
        for s in msg.status
    ]


# --------------------------------------------------------------------------- tf


def static_transforms(
    rig: Any, stamp: float, types: MessageTypes, frame_id: str = "map"
) -> list[Any]:
    """``geometry_msgs/TransformStamped`` ``frame_id -> <camera>_optical`` for every rig camera.

    tf convention: the transform takes optical-frame coordinates into the world,
    so translation is the optical centre and rotation is ``R_world_camera``.
    """
    out = []
    header = header_to_msg(stamp, frame_id, types)
    for name in rig.names:
        pose = rig[name].pose
        transform = types.new(
            "geometry_msgs/msg/Transform",
            translation=_point(pose.position, types, "geometry_msgs/msg/Vector3"),
            rotation=_quaternion(pose.quaternion(), types),
        )
        out.append(
            types.new(
                "geometry_msgs/msg/TransformStamped",
                header=header,
                child_frame_id=f"{name}_optical",
                transform=transform,
            )
        )
    return out


def tf_message(transforms: Sequence[Any], types: MessageTypes) -> Any:
    """``tf2_msgs/TFMessage`` (what ``/tf_static`` carries) of some transforms."""
    return types.new("tf2_msgs/msg/TFMessage", transforms=list(transforms))
