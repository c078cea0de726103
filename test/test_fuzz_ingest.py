"""Random and corrupt ROS messages through the ingestion side: never a crash, never a warning.

Seeded, so a failure reproduces; each case is small, so the whole file runs in
a few seconds. Messages are real rosbags (Jazzy) instances, most of them
through CDR and back as a subscriber or a bag reader gets them. A direct
conversion may only raise its module's documented error (MessageError,
BagError) and must otherwise return finite, well-formed data; a replay over a
bag full of bad records must finish, skip each bad record with a warning naming
its topic, and account for every input message.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from uav_camera_array import messages as M
from uav_camera_array.bagio import BagError, BagReader, BagWriter
from uav_camera_array.calibration.io import Rig, save_rig
from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.csvio import read_detections
from uav_camera_array.pipeline import replay
from uav_camera_array.types import DetectionFrame, Detections, TrackEstimate, TrackSet

T = M.rosbags_types()
STORE = T.typestore

ENCODINGS = ["mono8", "MONO8", "8UC1", "mono16", "16UC1", "bgr8", "rgb8", "bgra8", "rgba8",
             "bgr16", "rgb16", "8UC3", "bayer_rggb8", "bayer_gbrg8", "32FC1", "yuv422", "", "mono"]  # fmt: skip
BYTES_PER_PIXEL = {"mono8": 1, "8uc1": 1, "mono16": 2, "16uc1": 2, "bgr8": 3, "rgb8": 3,
                   "bgra8": 4, "rgba8": 4, "bgr16": 6, "rgb16": 6, "8uc3": 3,
                   "bayer_rggb8": 1, "bayer_gbrg8": 1}  # fmt: skip


def strict_json(path):
    """The JSON document at ``path``; NaN/Infinity (not JSON) raise."""

    def refuse(name):
        raise ValueError(f"{path}: {name} is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def cdr(msg):
    return STORE.deserialize_cdr(bytes(STORE.serialize_cdr(msg, msg.__msgtype__)), msg.__msgtype__)


def header(stamp: float, frame_id: str = "f"):
    sec, nsec = divmod(M.seconds_to_ns(stamp), 1_000_000_000)
    time = T.new("builtin_interfaces/msg/Time", sec=int(sec), nanosec=int(nsec))
    return T.new("std_msgs/msg/Header", stamp=time, frame_id=frame_id)


# --------------------------------------------------------------------------- generators


def random_image_msg(rng: np.random.Generator, stamp: float = 1.0):
    """A sensor_msgs/Image, consistent or not; returns it and whether it is consistent."""
    enc = str(rng.choice(ENCODINGS))
    h, w = (int(v) for v in rng.integers(0, 24, 2))
    bpp = BYTES_PER_PIXEL.get(enc.lower())
    row = w * (bpp or 1)
    step = row + int(rng.choice([0, 0, 0, 1, 3, -1, -row - 5]))
    n = max(step, 0) * h + int(rng.choice([0, 0, 0, 2, -1, -h * max(step, 0)]))
    if rng.random() < 0.05:
        h, w, step = 2**31 - 1, 2**31 - 1, 2**32 - 1  # a header that lies about the size
    valid = bpp is not None and h > 0 and w > 0 and step >= row and n >= step * h
    msg = T.new("sensor_msgs/msg/Image", header=header(stamp), height=h, width=w,
                encoding=enc, is_bigendian=int(rng.integers(0, 2)), step=max(step, 0),
                data=rng.integers(0, 256, max(n, 0)).astype(np.uint8))  # fmt: skip
    return msg, valid


def random_compressed_msg(rng: np.random.Generator, stamp: float = 1.0):
    """A sensor_msgs/CompressedImage of an encodable image, damaged or not, or garbage."""
    kind = int(rng.integers(0, 6))
    shape = (int(rng.integers(1, 20)), int(rng.integers(1, 20)))
    channels = int(rng.choice([1, 3, 4]))
    dtype = rng.choice([np.uint8, np.uint16, np.int16, np.float32])
    ext = str(rng.choice([".png", ".tiff", ".jpg"]))
    img = (rng.random(shape + ((channels,) if channels > 1 else ())) * 200).astype(dtype)
    if ext == ".jpg" or (ext == ".png" and dtype not in (np.uint8, np.uint16)):
        img = img.astype(np.uint8)
    data = bytes(cv2.imencode(ext, img)[1])
    fmt = f"mono8; {ext[1:]} compressed"
    if kind == 1:
        data = data[: int(rng.integers(0, len(data)))]  # truncated
    elif kind == 2:
        buf = bytearray(data)
        for i in rng.integers(0, len(buf), int(rng.integers(1, 6))):
            buf[i] = int(rng.integers(0, 256))  # flipped bytes
        data = bytes(buf)
    elif kind == 3:
        data = rng.integers(0, 256, int(rng.integers(0, 64))).astype(np.uint8).tobytes()
    elif kind == 4:
        fmt = "16UC1; compressedDepth png"
        data = bytes(12) + data if rng.random() < 0.7 else data[:5]
    msg = T.new("sensor_msgs/msg/CompressedImage", header=header(stamp), format=fmt,
                data=np.frombuffer(data, np.uint8).copy())  # fmt: skip
    return msg


def random_value_columns(rng: np.random.Generator, names, n: int) -> dict[str, np.ndarray]:
    cols = {}
    for name in names:
        col = rng.uniform(-50, 400, n)
        bad = rng.random(n) < 0.1
        col[bad] = rng.choice([np.nan, np.inf, -np.inf, 1e30, -1e30], int(bad.sum()))
        cols[name] = col
    return cols


def random_cloud(rng: np.random.Generator, names, stamp: float = 1.0):
    """A PointCloud2 with ``names`` (some dropped, some extra), in a random layout."""
    n = int(rng.integers(0, 8))
    cols = random_value_columns(rng, names, n)
    msg = M.pointcloud_to_msg(stamp, "f", cols, T)
    kind = int(rng.integers(0, 8))
    if kind == 1:  # a foreign layout: float64 / int16 fields, padding, big endian
        order = ">" if rng.random() < 0.5 else "<"
        kinds = [rng.choice(["f4", "f8", "i2", "u1"]) for _ in names]
        offsets, off = [], 0
        for k in kinds:
            offsets.append(off)
            off += np.dtype(k).itemsize + int(rng.integers(0, 3))
        dt = np.dtype({"names": list(names), "formats": [order + k for k in kinds],
                       "offsets": offsets, "itemsize": off})  # fmt: skip
        table = np.zeros(n, dt)
        for name, k in zip(names, kinds):
            v = np.nan_to_num(cols[name], posinf=1e6, neginf=-1e6)
            if k[0] in "iu":
                info = np.iinfo(k)
                v = np.clip(np.rint(v), info.min, info.max)
            table[name] = v
        datatype = {"f4": 7, "f8": 8, "i2": 3, "u1": 2}
        msg.fields = [T.new("sensor_msgs/msg/PointField", name=nm, offset=o,
                            datatype=datatype[str(k)], count=1)
                      for nm, o, k in zip(names, offsets, kinds)]  # fmt: skip
        msg.point_step, msg.row_step, msg.is_bigendian = off, off * n, order == ">"
        msg.data = T.uint8_array(table)
    elif kind == 2:
        msg.fields = [f for f in msg.fields if rng.random() < 0.7]  # a field missing
    elif kind == 3:
        msg.point_step = int(rng.choice([0, 1, 7, 2**32 - 1]))
    elif kind == 4:
        msg.row_step = int(rng.choice([1, 2**32 - 1, msg.row_step + 4]))
        msg.height = int(rng.choice([0, 1, 2, 2**31]))
    elif kind == 5:
        msg.data = msg.data[: int(rng.integers(0, len(msg.data) + 1))]
    elif kind == 6 and msg.fields:
        f = msg.fields[int(rng.integers(0, len(msg.fields)))]
        f.datatype = int(rng.choice([0, 9, 255, 8]))
        f.count = int(rng.choice([0, 2, 2**31]))
        f.offset = int(rng.choice([3, 2**32 - 1, f.offset]))
    return msg


def random_bytes(rng: np.random.Generator) -> bytes:
    """CDR-looking bytes that do not deserialise as any message of ours (too short)."""
    return (
        b"\x00\x01\x00\x00"
        + rng.integers(0, 256, int(rng.integers(0, 6))).astype(np.uint8).tobytes()
    )


# --------------------------------------------------------------------------- conversions


@pytest.mark.parametrize("seed", [11, 12])
def test_image_conversion_survives_random_messages(seed, strict):
    rng = np.random.default_rng(seed)
    decoded = 0
    for _ in range(150):
        msg, valid = random_image_msg(rng)
        if rng.random() < 0.7 and msg.height < 2**16:
            msg = cdr(msg)
        try:
            img = M.image_from_msg(msg)
        except M.MessageError as exc:
            assert not valid, f"a consistent {msg.encoding} image was refused: {exc}"
            assert "\n" not in str(exc)
            continue
        assert valid, f"an inconsistent image ({msg.encoding}) was decoded"
        assert img.shape == (msg.height, msg.width) and img.dtype in (np.uint8, np.uint16)
        if msg.encoding.lower() in ("mono8", "8uc1"):
            data = np.asarray(msg.data, np.uint8)[: msg.step * msg.height]
            np.testing.assert_array_equal(img, data.reshape(msg.height, msg.step)[:, : msg.width])
        decoded += 1
    assert decoded > 20


def test_image_builders_round_trip_or_refuse_random_arrays(strict):
    rng = np.random.default_rng(10)
    built = 0
    for _ in range(80):
        shape = tuple(int(v) for v in rng.integers(0, 12, int(rng.choice([1, 2, 2, 2, 3]))))
        dtype = rng.choice([np.uint8, np.uint16, np.uint16, np.int16, np.float32])
        img = (rng.random(shape) * 1000).astype(dtype)
        build = M.compressed_image_to_msg if rng.random() < 0.5 else M.image_to_msg
        params = {}
        if build is M.compressed_image_to_msg and rng.random() < 0.3:
            params = {"png_level": int(rng.integers(-2, 12)),
                      "png_params": tuple(int(v) for v in rng.integers(0, 20, int(rng.integers(0, 4))))}  # fmt: skip
        try:
            msg = build(img, float(rng.uniform(0, 1e9)), "f", T, **params)
        except M.MessageError as exc:
            assert "\n" not in str(exc)
            continue
        np.testing.assert_array_equal(M.image_from_msg(cdr(msg)), img)
        built += 1
    assert built > 15


@pytest.mark.parametrize("seed", [13, 14])
def test_compressed_image_conversion_survives_damage(seed, strict):
    rng = np.random.default_rng(seed)
    decoded = 0
    for _ in range(120):
        msg = cdr(random_compressed_msg(rng))
        try:
            img = M.image_from_msg(msg)
        except M.MessageError as exc:
            assert "sensor_msgs/CompressedImage" in str(exc) and "\n" not in str(exc)
            continue
        assert img.ndim == 2 and img.size > 0 and img.dtype in (np.uint8, np.uint16)
        decoded += 1
    assert decoded > 20


@pytest.mark.parametrize("seed", [15, 16])
def test_point_cloud_readers_survive_random_layouts_and_values(seed, strict):
    rng = np.random.default_rng(seed)
    read = 0
    readers = [
        (M.DETECTION_FIELDS, lambda m: M.detections_from_msg(m, "cam0").detections,
         lambda d: (d.uv, d.area, d.intensity)),
        (M.OBSERVATION_FIELDS, M.observations_from_msg, lambda o: (o.uv, o.group, o.camera)),
        (M.TRACK_FIELDS, lambda m: M.tracks_from_msg(m, "/truth"),
         lambda ts: [a for t in ts.tracks for a in (t.position, t.velocity, t.covariance)]),
    ]  # fmt: skip
    for it in range(240):
        names, convert, arrays = readers[it % 3]
        msg = random_cloud(rng, names)
        if msg.height < 2**16:
            msg = cdr(msg)
        try:
            out = convert(msg)
        except M.MessageError as exc:
            assert "\n" not in str(exc)
            continue
        for arr in arrays(out):
            assert np.isfinite(arr).all()
        read += 1
    assert read > 80


def random_camera_info(rng: np.random.Generator):
    """A calibrated CameraInfo, with one field (sometimes none) made bad."""
    model = str(rng.choice(["plumb_bob", "rational_polynomial", "equidistant", "fisheye"]))
    n_d = {"plumb_bob": 5, "rational_polynomial": 8}.get(model, 4)
    fields = {
        "width": 640, "height": 480, "distortion_model": model,
        "k": np.array([300.0, 0, 320, 0, 310, 240, 0, 0, 1]) + rng.normal(0, 5, 9) * [1, 0, 1, 0, 1, 1, 0, 0, 0],
        "d": rng.normal(0, 0.05, int(rng.integers(0, n_d + 1))),
    }  # fmt: skip
    which = int(rng.integers(0, 9))
    if which == 1:
        fields["k"][int(rng.choice([0, 4, 8, 2]))] = rng.choice([0.0, -5.0, np.nan, np.inf])
    elif which == 2:
        fields["k"] = fields["k"][: int(rng.integers(0, 9))]
    elif which == 3:
        fields["d"] = np.append(fields["d"], rng.normal(0, 0.1, int(rng.integers(n_d + 1, 12))))
    elif which == 4 and fields["d"].size:
        fields["d"][int(rng.integers(0, fields["d"].size))] = rng.choice([np.nan, np.inf, 1e300])
    elif which == 5:
        fields[str(rng.choice(["width", "height"]))] = int(rng.choice([0, 2**32 - 1]))
    elif which == 6:
        fields["distortion_model"] = str(rng.choice(["", "x", "equidistant "]))
    return T.new("sensor_msgs/msg/CameraInfo", header=header(1.0), **fields)


def test_camera_info_conversion_survives_random_messages(strict):
    rng = np.random.default_rng(17)
    read = 0
    for _ in range(150):
        msg = random_camera_info(rng)
        try:
            intr = M.camera_info_from_msg(msg if len(msg.k) != 9 else cdr(msg), "cam0")
        except M.MessageError as exc:
            assert "sensor_msgs/CameraInfo" in str(exc) and "\n" not in str(exc)
            continue
        assert np.isfinite(intr.K).all() and np.isfinite(intr.D).all()
        assert intr.width > 0 and intr.height > 0
        read += 1
    assert read > 40


def test_stamps_odometry_and_diagnostics_survive_random_messages(strict):
    rng = np.random.default_rng(18)
    for _ in range(200):
        sec = int(rng.integers(-(2**31), 2**31))
        nsec = int(rng.integers(0, 2**32))
        t = M.stamp_from_msg(cdr(T.new("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)))
        assert np.isfinite(t)
        try:
            back = M.stamp_to_msg(t, T)
        except M.MessageError:
            assert t < 0
            continue
        assert 0 <= back.nanosec < 1_000_000_000
        odom = T.new("nav_msgs/msg/Odometry", header=header(abs(t)))
        odom.pose.pose.position.x = float(rng.uniform(-1e3, 1e3))
        odom.twist.covariance = rng.normal(0, 1, 36)
        if rng.random() < 0.2:
            odom.pose.covariance = rng.normal(0, 1, int(rng.integers(0, 40)))
        try:
            est = M.odometry_from_msg(odom)
        except M.MessageError:
            continue
        assert np.isfinite(est.position).all() and np.isfinite(est.covariance).all()
        status = T.new("diagnostic_msgs/msg/DiagnosticStatus", name="n",
                       level=int(rng.integers(0, 128)))  # fmt: skip
        arr = cdr(T.new("diagnostic_msgs/msg/DiagnosticArray", header=header(1.0), status=[status]))
        if rng.random() < 0.5:  # as rclpy delivers a byte field: bytes
            raw = bytes(rng.integers(0, 8, int(rng.integers(0, 3))).astype(np.uint8))
            status = SimpleNamespace(name="n", level=raw, message="", hardware_id="", values=[])
            arr = SimpleNamespace(status=[status])
        try:
            [d] = M.diagnostics_from_msg(arr)
        except M.MessageError:
            level = status.level
            assert len(level) != 1 or level[0] > 3 if isinstance(level, bytes) else level > 3
            continue
        assert d["level"] in range(4)


# --------------------------------------------------------------------------- bags


def test_bag_round_trip_survives_bad_stamps_and_garbage_records(tmp_path, strict):
    rng = np.random.default_rng(19)
    for storage in ("mcap", "sqlite3"):
        path = tmp_path / storage
        written, garbage = [], []
        with BagWriter(path, storage=storage) as bag:
            bag.add_topic("/cam0/image_raw/compressed", "sensor_msgs/msg/CompressedImage")
            for i in range(40):
                stamp = float(rng.choice([i * 0.1, -0.5, np.nan, np.inf, 1e12, 2.0**64]))
                if rng.random() < 0.25:
                    bag.write("/cam0/image_raw/compressed", random_bytes(rng), i * 0.1)
                    garbage.append(M.seconds_to_ns(i * 0.1))
                    continue
                if rng.random() < 0.1:  # neither a message nor bytes
                    with pytest.raises(BagError, match="expected a message or CDR bytes"):
                        bag.write("/cam0/image_raw/compressed", [str(i)], i * 0.1)
                    continue
                try:
                    bag.write("/cam0/image_raw/compressed", random_compressed_msg(rng, i), stamp)
                except BagError as exc:
                    assert "/cam0/image_raw/compressed: log time" in str(exc)
                    continue
                written.append(M.seconds_to_ns(stamp))
        with BagReader(path) as bag:
            got = [m.log_time for m in bag.messages()]
            assert sorted(got) == sorted(written)
            assert bag.stats.skipped == len(garbage)
        with BagReader(path) as bag:  # raw records: stamps read from the CDR header
            assert all(np.isfinite(m.stamp) for m in bag.messages(raw=True))
            for _ in range(6):
                lo, hi = rng.choice([-np.inf, 0.0, 1.5, 3.0, 1e12, np.inf, np.nan], 2)
                try:
                    got = [m.log_time for m in bag.messages(raw=True, start=lo, stop=hi)]
                except BagError as exc:
                    assert np.isnan([lo, hi]).any() and "is not a number" in str(exc)
                    continue
                # rosbags: start inclusive, stop exclusive
                every = written + garbage
                assert got == sorted(ns for ns in every if lo * 1e9 <= ns < hi * 1e9)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_reading_a_damaged_bag_file_raises_only_bag_error(tmp_path, strict, storage):
    rng = np.random.default_rng(20)
    path = tmp_path / "bag"
    with BagWriter(path, storage=storage) as bag:
        for i in range(20):
            t = 1.0 + i
            bag.write("/cam0/image_raw/compressed", random_compressed_msg(rng, t), t)
            frame = DetectionFrame("cam0", t, Detections([[1.0, 2.0]], [1.0], [1.0]))
            bag.write("/cam0/detections", M.detections_to_msg(frame, "f", T), t)
    storage_file = next(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    pristine = storage_file.read_bytes()
    outcomes = {"read": 0, "error": 0}
    for trial in range(24):
        data = bytearray(pristine)
        if trial % 3 == 0:  # flipped bytes
            for i in rng.integers(0, len(data), int(rng.integers(1, 20))):
                data[i] = int(rng.integers(0, 256))
        elif trial % 3 == 1:  # truncated
            data = data[: int(rng.integers(0, len(data)))]
        else:  # a zeroed run
            i = int(rng.integers(0, len(data) - 64))
            data[i : i + 64] = bytes(64)
        storage_file.write_bytes(bytes(data))
        try:
            with BagReader(path) as bag:
                for m in bag.messages():
                    try:
                        if m.topic.endswith("/compressed"):
                            M.image_from_msg(m.msg)
                        else:
                            M.detections_from_msg(m.msg, "cam0")
                    except M.MessageError:
                        pass
            outcomes["read"] += 1
        except BagError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc)
            outcomes["error"] += 1
    assert outcomes["read"] and outcomes["error"]


# --------------------------------------------------------------------------- replay

W, H, F = 64, 48, 50.0
T0 = 1_700_000_000.0
CAMERAS = ("cam0", "cam1", "cam2")


def small_rig() -> Rig:
    spots = [(-25.0, -20.0), (25.0, -20.0), (0.0, 30.0)]
    return Rig([
        Camera(name, Intrinsics.create(W, H, F, name=name),
               Pose.look_at((x, y, 1.0), (0.0, 0.0, 20.0)))
        for name, (x, y) in zip(CAMERAS, spots)
    ])  # fmt: skip


def uav(t: float) -> np.ndarray:
    return np.array([4 * np.cos(t), 4 * np.sin(t), 20.0])


def spot_frame(rng: np.random.Generator, cam: Camera, t: float) -> np.ndarray:
    img = rng.normal(10.0, 2.0, (H, W))
    u, v = cam.project(uav(t)[None])[0]
    ys, xs = np.mgrid[0:H, 0:W]
    img += 150.0 * np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * 1.2**2))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def bad_image_record(rng: np.random.Generator, cam: Camera, t: float, compressed: bool):
    """A broken image record of one of the kinds a bag may hold, and its drop category."""
    kind = int(rng.integers(0, 5))
    if kind == 0:
        return random_bytes(rng), "bad"
    if kind == 1:  # stamped before time 0
        img = spot_frame(rng, cam, t)
        build = M.compressed_image_to_msg if compressed else M.image_to_msg
        msg = build(img, 1.0, "f", T)
        msg.header.stamp.sec = -int(rng.integers(1, 100))
        return msg, "bad"
    if kind == 2:  # the wrong size for the calibration
        return (M.compressed_image_to_msg if compressed else M.image_to_msg)(
            np.zeros((H + 2, W), np.uint8), t, "f", T
        ), "size"
    if compressed:
        return random_compressed_msg(rng, t), "decode"
    while True:
        msg, valid = random_image_msg(rng, t)
        if not valid:
            return msg, "decode"


@pytest.mark.parametrize("seed,workers", [(21, 1), (22, 2)])
def test_replay_of_an_image_bag_with_bad_records_skips_them_and_carries_on(
    tmp_path, strict, seed, workers
):
    rng = np.random.default_rng(seed)
    rig = small_rig()
    save_rig(tmp_path / "calib", rig)
    suffix = {"cam0": "/image_raw", "cam1": "/image_raw", "cam2": "/image_raw/compressed"}
    expected_bad = {"bad": 0, "truth": 0}
    sent = dict.fromkeys(CAMERAS, 0)
    sizes = dict.fromkeys(CAMERAS, 0)  # at least these (a damaged PNG may decode to any size)
    with BagWriter(tmp_path / "bag") as bag:
        for cam in CAMERAS:
            mtype = "CompressedImage" if cam == "cam2" else "Image"
            bag.add_topic(f"/{cam}{suffix[cam]}", f"sensor_msgs/msg/{mtype}")
        bag.add_topic("/ground_truth/tracks", "sensor_msgs/msg/PointCloud2")
        for k in range(10):
            t = T0 + k * 0.05
            if rng.random() < 0.2:
                bag.write("/ground_truth/tracks", random_bytes(rng), t)
                expected_bad["truth"] += 1
            else:
                est = TrackEstimate(t, 0, uav(t - T0), (0, 0, 0), np.eye(6) * 1e-6)
                truth = M.tracks_to_msg(TrackSet(t, (est,)), T)
                if rng.random() < 0.3:
                    truth = random_cloud(rng, M.TRACK_FIELDS, t)
                    try:
                        M.tracks_from_msg(cdr(truth))
                    except M.MessageError:
                        expected_bad["truth"] += 1
                bag.write("/ground_truth/tracks", truth, t)
            if rng.random() < 0.2:
                bag.write("/unknown/topic", T.new("std_msgs/msg/String", data="x"), t)
            for i, cam in enumerate(rig.cameras):
                ts = t + 0.002 * i
                topic = f"/{cam.name}{suffix[cam.name]}"
                sent[cam.name] += 1
                if rng.random() < 0.35:
                    rec, what = bad_image_record(rng, cam, ts - T0, cam.name == "cam2")
                    expected_bad["bad"] += what == "bad"
                    sizes[cam.name] += what == "size"
                    bag.write(topic, rec, ts)
                    continue
                img = spot_frame(rng, cam, ts - T0)
                build = M.compressed_image_to_msg if cam.name == "cam2" else M.image_to_msg
                bag.write(topic, build(img, ts, f"{cam.name}_optical", T), ts)
    result = replay(tmp_path / "bag", tmp_path / "calib", tmp_path / "out",
                    workers=workers, plots=False, progress=False)  # fmt: skip
    report = result.report
    assert report["status"] == "ok"
    drops = report["drops"]
    assert drops["undeserializable_messages"] == expected_bad["bad"] + expected_bad["truth"]
    for cam, n in sizes.items():
        assert drops["image_size_mismatch"].get(cam, 0) >= n
    # Every image record is a frame or a counted drop.
    counted = sum(report["counts"]["frames"].values()) + sum(drops["image_decode_failed"].values())
    counted += sum(drops["image_size_mismatch"].values()) + expected_bad["bad"]
    assert counted == sum(sent.values())
    for w in report["warnings"]:
        assert "\n" not in w
        if "skipped" in w:
            assert str(tmp_path / "bag") in w and ("/cam" in w or "/ground_truth" in w), w
    assert strict_json(tmp_path / "out" / "report.json")["status"] == "ok"
    tracks = np.loadtxt(tmp_path / "out" / "tracks.csv", delimiter=",", skiprows=1, ndmin=2)
    assert np.isfinite(tracks).all()
    with BagReader(tmp_path / "out" / "bag") as out:
        assert sum(1 for _ in out.messages()) == out.message_count and out.stats.skipped == 0


@pytest.mark.parametrize("seed", [23, 24])
def test_replay_of_a_detections_bag_with_bad_records_skips_them_and_carries_on(
    tmp_path, strict, seed
):
    rng = np.random.default_rng(seed)
    rig = small_rig()
    save_rig(tmp_path / "calib", rig)
    bad = 0
    with BagWriter(tmp_path / "bag") as bag:
        for cam in CAMERAS:
            bag.add_topic(f"/{cam}/detections", "sensor_msgs/msg/PointCloud2")
        for k in range(24):
            t = T0 + k * 0.05
            for i, cam in enumerate(rig.cameras):
                ts = t + 0.002 * i
                topic = f"/{cam.name}/detections"
                r = rng.random()
                if r < 0.1:
                    bag.write(topic, random_bytes(rng), ts)
                    bad += 1
                    continue
                if r < 0.4:
                    msg = random_cloud(rng, M.DETECTION_FIELDS, ts)
                    if rng.random() < 0.2:
                        msg.header.stamp.sec = -1
                    bag.write(topic, msg, ts)
                    continue
                uv = cam.project(uav(ts - T0)[None]) + rng.normal(0, 0.05, (1, 2))
                frame = DetectionFrame(cam.name, ts, Detections(uv, [3.0], [200.0]))
                bag.write(topic, M.detections_to_msg(frame, f"{cam.name}_optical", T), ts)
    result = replay(tmp_path / "bag", tmp_path / "calib", tmp_path / "out",
                    plots=False, progress=False)  # fmt: skip
    report = result.report
    assert report["status"] == "ok"
    assert report["drops"]["undeserializable_messages"] >= bad
    counted = (
        sum(report["counts"]["frames"].values()) + report["drops"]["undeserializable_messages"]
    )
    assert counted == 24 * len(CAMERAS)
    assert report["counts"]["track_rows"] > 0
    assert strict_json(tmp_path / "out" / "report.json")["status"] == "ok"
    frames = list(read_detections(tmp_path / "out" / "detections.csv"))
    assert len(frames) == sum(report["counts"]["frames"].values())
    for frame in frames:
        d = frame.detections
        assert np.isfinite(d.uv).all() and np.isfinite(d.area).all()
        assert np.isfinite(d.intensity).all()
    tracks = np.loadtxt(tmp_path / "out" / "tracks.csv", delimiter=",", skiprows=1, ndmin=2)
    assert np.isfinite(tracks).all()
