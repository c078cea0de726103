"""The rclpy construction path, against stand-in message classes as strict as rclpy's.

rclpy cannot be installed here, so these classes are generated from the Jazzy
definitions in rosbags and enforce what rosidl_generator_py's setters assert:
keyword arguments only, ``int`` (not NumPy) for integer fields, ``float`` for
float fields, ``bytes`` of length 1 for ``byte``, ``array.array`` or sequences of
the right element type for arrays, nested messages of the right class.
"""

from __future__ import annotations

import array
import sys
import types as pytypes

import numpy as np
import pytest

from uav_camera_array import messages as M
from uav_camera_array.camera import Intrinsics, Pose
from uav_camera_array.types import DetectionFrame, Detections, Observations, TrackEstimate, TrackSet

STORE = M.rosbags_types().typestore
INTS = {"int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "char"}
FLOATS = {"float32", "float64"}
TYPECODES = {"uint8": "B", "float64": "d", "float32": "f", "int32": "i", "uint32": "I"}


def _check(value, node, where):
    kind, spec = node
    if kind == 1:
        base = spec[0]
        ok = {
            "string": lambda v: isinstance(v, str),
            "bool": lambda v: isinstance(v, bool),
            "byte": lambda v: isinstance(v, bytes) and len(v) == 1,
        }.get(base)
        if ok is None and base in INTS:
            ok = lambda v: isinstance(v, int) and not isinstance(v, bool)  # noqa: E731
        if ok is None and base in FLOATS:
            ok = lambda v: isinstance(v, float)  # noqa: E731
        assert ok(value), f"{where}: {type(value).__name__} {value!r} for a {base} field"
        return
    if kind == 2:
        assert type(value).__name__ == spec.split("/")[-1], f"{where}: {type(value)} for {spec}"
        return
    sub, size = spec
    if sub[0] == 1 and isinstance(value, array.array):
        assert value.typecode == TYPECODES[sub[1][0]], f"{where}: array typecode {value.typecode}"
        items = []
    elif sub[0] == 1 and isinstance(value, np.ndarray) and kind == 3:
        assert value.dtype == np.dtype(sub[1][0]) and value.size == size, f"{where}: {value.dtype}"
        items = []
    else:
        assert isinstance(value, list | tuple), f"{where}: {type(value).__name__} for an array"
        items = value
        if kind == 3:
            assert len(items) == size, f"{where}: {len(items)} items, expected {size}"
    for i, item in enumerate(items):
        _check(item, sub, f"{where}[{i}]")


def _make_class(msgtype):
    _, fields = STORE.fielddefs[msgtype]

    def __init__(self, **kwargs):
        unknown = set(kwargs) - {n for n, _ in fields}
        assert not unknown, f"{msgtype}: unknown fields {unknown}"
        for name, node in fields:
            if name in kwargs:
                _check(kwargs[name], node, f"{msgtype}.{name}")
                setattr(self, name, kwargs[name])
            else:
                setattr(self, name, _default(node))

    return type(msgtype.split("/")[-1], (), {"__init__": __init__})


def _default(node):
    kind, spec = node
    if kind == 1:
        return {"string": "", "bool": False, "byte": b"\x00"}.get(
            spec[0], 0.0 if spec[0] in FLOATS else 0
        )
    if kind == 2:
        return CLASSES[spec]()
    sub, size = spec
    if kind == 3 and sub[0] == 1:
        return np.zeros(size)
    return [] if kind == 4 else [_default(sub) for _ in range(size)]


CLASSES = {name: _make_class(name) for name in STORE.fielddefs if "/msg/" in name}


@pytest.fixture()
def rclpy_like(monkeypatch):
    packages = {}
    for name, cls in CLASSES.items():
        pkg = name.split("/")[0]
        module = packages.setdefault(pkg, pytypes.ModuleType(f"{pkg}.msg"))
        setattr(module, cls.__name__, cls)
    for pkg, module in packages.items():
        monkeypatch.setitem(sys.modules, pkg, pytypes.ModuleType(pkg))
        monkeypatch.setitem(sys.modules, f"{pkg}.msg", module)
    return M.rclpy_types()


def track(tid=2):
    return TrackEstimate(
        3.5, tid, (np.float64(1.0), 2, 3.5), np.array([0.5, 0, -1]), np.eye(6) * 0.09
    )


def test_images_build_and_read_back(rclpy_like):
    img = np.arange(12 * 10, dtype=np.uint8).reshape(12, 10)
    raw = M.image_to_msg(img, 1.25, "cam0_optical", rclpy_like)
    np.testing.assert_array_equal(M.image_from_msg(raw), img)
    png = M.compressed_image_to_msg(img, 1.25, "cam0_optical", rclpy_like)
    np.testing.assert_array_equal(M.image_from_msg(png), img)
    assert M.stamp_from_msg(png.header) == 1.25


def test_camera_info_builds_and_reads_back(rclpy_like):
    intr = Intrinsics.create(
        640, 480, 500.0, model="equidistant", D=[0.1, 0.01, 0.0, 0.0], name="c"
    )
    assert (
        M.camera_info_from_msg(M.camera_info_to_msg(intr, 0.0, "c_optical", rclpy_like), "c")
        == intr
    )


def test_point_clouds_build_and_read_back(rclpy_like):
    frame = DetectionFrame(
        "c", 2.0, Detections(np.array([[1.5, 2.5]]), np.array([3.0]), np.array([4.0]))
    )
    back = M.detections_from_msg(M.detections_to_msg(frame, "c_optical", rclpy_like), "c")
    np.testing.assert_array_equal(back.uv, frame.uv)
    obs = Observations(2.0, np.array([0, 0]), np.array([0, 1]), np.array([[1.0, 2.0], [3.0, 4.0]]))
    np.testing.assert_array_equal(
        M.observations_from_msg(M.observations_to_msg(obs, rclpy_like)).uv, obs.uv
    )
    ts = TrackSet(3.5, (track(),))
    assert M.tracks_from_msg(M.tracks_to_msg(ts, rclpy_like)).tracks[0].track_id == 2


def test_integer_point_fields_build_as_uint32_and_keep_ids_beyond_float32(rclpy_like):
    # 2**24 + 1 is the first integer float32 cannot hold.
    ts = TrackSet(3.5, (track(2**24), track(2**24 + 1)))
    msg = M.tracks_to_msg(ts, rclpy_like)
    assert [f.datatype for f in msg.fields] == [7] * 7 + [6]
    assert [t.track_id for t in M.tracks_from_msg(msg).tracks] == [2**24, 2**24 + 1]
    obs = Observations(2.0, np.array([2**24 + 1]), np.array([2**24 + 3]), np.array([[1.0, 2.0]]))
    back = M.observations_from_msg(M.observations_to_msg(obs, rclpy_like))
    assert (back.group.tolist(), back.camera.tolist()) == ([2**24 + 1], [2**24 + 3])


def test_poses_odometry_markers_diagnostics_and_tf_build(rclpy_like):
    t = track()
    assert M.pose_to_msg(t, rclpy_like).pose.position.x == 1.0
    assert len(M.pose_cov_to_msg(t, rclpy_like).pose.covariance) == 36
    back = M.odometry_from_msg(M.odometry_to_msg(t, rclpy_like), track_id=2)
    np.testing.assert_array_equal(back.velocity, t.velocity)
    markers = M.markers_to_msg(TrackSet(3.5, (t, track(7))), rclpy_like)
    assert len(markers.markers) == 7
    diag = M.diagnostics_to_msg(
        [{"name": "n", "level": "ERROR", "values": {"a": 1.0}}], 1.0, rclpy_like
    )
    assert M.diagnostics_from_msg(diag)[0]["level"] == 2

    class Rig:
        names = ("c",)

        def __getitem__(self, name):
            return pytypes.SimpleNamespace(pose=Pose.look_at([0.0, 0, 1], [0.0, 10, 1]))

    (tf,) = M.static_transforms(Rig(), 0.0, rclpy_like)
    assert tf.child_frame_id == "c_optical"
    assert len(M.tf_message([tf], rclpy_like).transforms) == 1


def test_the_stand_in_classes_are_as_strict_as_rclpy(rclpy_like):
    with pytest.raises(AssertionError, match="int 1 for a float64 field"):
        rclpy_like.new("geometry_msgs/msg/Point", x=1)
    with pytest.raises(AssertionError, match="int64 .* for a uint32 field"):
        rclpy_like.new("sensor_msgs/msg/Image", height=np.int64(4))
    with pytest.raises(AssertionError, match="for a byte field"):
        rclpy_like.new("diagnostic_msgs/msg/DiagnosticStatus", level=1)
