"""Message conversions, each checked through real CDR serialisation (Jazzy definitions)."""

from __future__ import annotations

import array
import warnings

import cv2
import numpy as np
import pytest

from uav_camera_array import messages as M
from uav_camera_array.camera import Intrinsics, Pose
from uav_camera_array.types import DetectionFrame, Detections, Observations, TrackEstimate, TrackSet

T = M.rosbags_types()


def cdr(msg):
    """What a subscriber or a bag reader gets back: serialise and deserialise."""
    store = T.typestore
    return store.deserialize_cdr(bytes(store.serialize_cdr(msg, msg.__msgtype__)), msg.__msgtype__)


def track(tid=3, pos=(10.0, -4.0, 55.0), vel=(1.0, 2.0, -0.5), sigma=0.2, vsigma=0.3, stamp=12.25):
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.diag([sigma**2, 2 * sigma**2, 3 * sigma**2])
    cov[0, 1] = cov[1, 0] = 0.5 * sigma**2
    cov[3:, 3:] = np.eye(3) * vsigma**2
    return TrackEstimate(stamp, tid, pos, vel, cov)


# --------------------------------------------------------------------------- time


@pytest.mark.parametrize(
    "sec,nsec", [(0, 0), (1, 500_000_000), (12, 1), (1234, 999_999_999), (86_400, 123_456_789)]
)
def test_stamp_round_trip_is_exact_to_the_nanosecond(sec, nsec):
    msg = T.new("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)
    back = cdr(M.stamp_to_msg(M.stamp_from_msg(msg), T))
    assert (back.sec, back.nanosec) == (sec, nsec)


def test_stamp_just_below_a_second_carries_into_sec():
    msg = M.stamp_to_msg(4.9999999999, T)
    assert (msg.sec, msg.nanosec) == (5, 0)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_stamp_rejects_negative_and_non_finite_times(bad):
    with pytest.raises(M.MessageError, match="builtin_interfaces/Time"):
        M.stamp_to_msg(bad, T)


def test_header_stamp_is_read_through_a_header():
    hdr = cdr(M.header_to_msg(3.25, "cam0_optical", T))
    assert M.stamp_from_msg(hdr) == 3.25 and hdr.frame_id == "cam0_optical"
    assert M.stamp_ns_from_msg(hdr) == 3_250_000_000


# --------------------------------------------------------------------------- images


def test_mono8_image_round_trips():
    img = np.random.default_rng(1).integers(0, 256, (48, 64), dtype=np.uint8)
    msg = cdr(M.image_to_msg(img, 1.5, "cam0_optical", T))
    assert (msg.encoding, msg.step, msg.width, msg.height) == ("mono8", 64, 64, 48)
    np.testing.assert_array_equal(M.image_from_msg(msg), img)


def test_mono16_image_round_trips_little_endian():
    img = np.random.default_rng(2).integers(0, 65536, (20, 30), dtype=np.uint16)
    msg = cdr(M.image_to_msg(img, 1.5, "cam0_optical", T))
    assert (msg.encoding, msg.step, msg.is_bigendian) == ("mono16", 60, 0)
    out = M.image_from_msg(msg)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, img)


def test_big_endian_mono16_with_padded_rows_decodes():
    img = np.random.default_rng(3).integers(0, 65536, (10, 7), dtype=np.uint16)
    step = 7 * 2 + 6  # 6 bytes of row padding
    rows = np.full((10, step), 0xAB, dtype=np.uint8)
    rows[:, :14] = img.astype(">u2").view(np.uint8).reshape(10, 14)
    msg = T.new(
        "sensor_msgs/msg/Image", header=M.header_to_msg(0.0, "c", T), height=10, width=7,
        encoding="mono16", is_bigendian=1, step=step, data=T.uint8_array(rows),
    )  # fmt: skip
    np.testing.assert_array_equal(M.image_from_msg(cdr(msg)), img)


@pytest.mark.parametrize(
    "encoding,code", [("bgr8", cv2.COLOR_BGR2GRAY), ("rgb8", cv2.COLOR_RGB2GRAY)]
)
def test_colour_images_are_converted_to_grey(encoding, code):
    colour = np.random.default_rng(4).integers(0, 256, (12, 16, 3), dtype=np.uint8)
    msg = T.new(
        "sensor_msgs/msg/Image", header=M.header_to_msg(0.0, "c", T), height=12, width=16,
        encoding=encoding, is_bigendian=0, step=48, data=T.uint8_array(colour),
    )  # fmt: skip
    np.testing.assert_array_equal(M.image_from_msg(cdr(msg)), cv2.cvtColor(colour, code))


def test_unsupported_encoding_is_named():
    msg = T.new(
        "sensor_msgs/msg/Image",
        height=1,
        width=1,
        encoding="32FC1",
        step=4,
        data=T.uint8_array(bytes(4)),
    )
    with pytest.raises(M.MessageError, match="32FC1"):
        M.image_from_msg(msg)


def test_image_data_shorter_than_step_times_height_is_an_error():
    msg = T.new(
        "sensor_msgs/msg/Image",
        height=4,
        width=4,
        encoding="mono8",
        step=4,
        data=T.uint8_array(bytes(15)),
    )
    with pytest.raises(M.MessageError, match="step\\*height"):
        M.image_from_msg(msg)


@pytest.mark.parametrize(
    "dtype,fmt", [(np.uint8, "mono8; png compressed"), (np.uint16, "mono16; png compressed")]
)
def test_png_compressed_image_round_trips_losslessly(dtype, fmt):
    img = np.random.default_rng(5).integers(0, np.iinfo(dtype).max, (40, 50), dtype=dtype)
    msg = cdr(M.compressed_image_to_msg(img, 2.0, "cam1_optical", T))
    assert msg.format == fmt
    assert bytes(msg.data[:8]) == b"\x89PNG\r\n\x1a\n"
    out = M.image_from_msg(msg)
    assert out.dtype == dtype
    np.testing.assert_array_equal(out, img)


def test_colour_compressed_image_decodes_to_grey():
    colour = np.random.default_rng(6).integers(0, 256, (10, 10, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".png", colour)
    msg = T.new(
        "sensor_msgs/msg/CompressedImage",
        format="bgr8; png compressed bgr8",
        data=T.uint8_array(buf),
    )
    np.testing.assert_array_equal(
        M.image_from_msg(cdr(msg)), cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY)
    )


def test_undecodable_compressed_image_is_an_error():
    msg = T.new(
        "sensor_msgs/msg/CompressedImage", format="png", data=T.uint8_array(b"not a png at all")
    )
    with pytest.raises(M.MessageError, match="does not decode"):
        M.image_from_msg(msg)


@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "bayer_rggb8"])
@pytest.mark.parametrize("height,width", [(0, 0), (0, 8), (8, 0)])
def test_image_without_pixels_is_an_error_for_every_encoding(encoding, height, width):
    # A 0x0 bgr8 frame used to reach cv2.cvtColor and raise cv2.error; mono8 came
    # back as an empty array.
    msg = T.new(
        "sensor_msgs/msg/Image", height=height, width=width, encoding=encoding, step=3 * width
    )
    with pytest.raises(M.MessageError, match=f"{height}x{width} has no pixels"):
        M.image_from_msg(cdr(msg))


@pytest.mark.parametrize("build", [M.image_to_msg, M.compressed_image_to_msg])
@pytest.mark.parametrize("shape", [(0, 4), (4, 0)])
def test_building_an_image_message_without_pixels_is_an_error(build, shape):
    # compressed_image_to_msg raised cv2.error; image_to_msg built a message that
    # image_from_msg refuses.
    with pytest.raises(M.MessageError, match="uint16 image with pixels, got"):
        build(np.zeros(shape, np.uint8), 1.0, "cam0_optical", T)


def test_png_params_opencv_refuses_are_an_error():
    img = np.zeros((4, 4), np.uint8)
    with pytest.raises(M.MessageError, match="PNG encoding failed"):
        M.compressed_image_to_msg(img, 1.0, "cam0_optical", T, png_params=(1,))


def _png_claiming(width: int, height: int) -> bytes:
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body) & 0xFFFFFFFF
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = chunk(b"IDAT", zlib.compress(bytes(100)))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + idat + chunk(b"IEND", b"")


def test_compressed_image_over_opencvs_pixel_limit_is_an_error():
    # imdecode raises cv2.error (not None) for a header claiming 10^10 pixels.
    msg = T.new(
        "sensor_msgs/msg/CompressedImage",
        format="png",
        data=T.uint8_array(_png_claiming(100_000, 100_000)),
    )
    with pytest.raises(M.MessageError, match="does not decode.*CV_IO_MAX_IMAGE_PIXELS"):
        M.image_from_msg(msg)


@pytest.mark.parametrize("dtype", [np.int16, np.int32, np.float64])
def test_colour_compressed_image_of_unsupported_pixel_type_is_an_error(dtype):
    # cvtColor refuses these types with cv2.error; the type is checked before it.
    ok, buf = cv2.imencode(".tiff", np.ones((6, 5, 3), dtype))
    msg = T.new("sensor_msgs/msg/CompressedImage", format="tiff", data=T.uint8_array(buf))
    with pytest.raises(M.MessageError, match=f"unsupported pixel type {np.dtype(dtype)}"):
        M.image_from_msg(msg)


# --------------------------------------------------------------------------- camera info


@pytest.mark.parametrize(
    "model,D",
    [
        ("plumb_bob", [-0.2, 0.05, 0.001, -0.002, 0.01]),
        ("rational_polynomial", [0.1, -0.05, 0.001, 0.002, 0.003, 0.2, -0.01, 0.004]),
        ("equidistant", [0.05, -0.01, 0.002, -0.0005]),
    ],
)
def test_camera_info_round_trips_every_model(model, D):
    intr = Intrinsics.create(1280, 1024, 900.0, 905.0, 640.5, 511.0, model=model, D=D, name="cam0")
    msg = cdr(M.camera_info_to_msg(intr, 1.0, "cam0_optical", T))
    assert msg.distortion_model == model
    np.testing.assert_array_equal(np.asarray(msg.r).reshape(3, 3), np.eye(3))
    np.testing.assert_array_equal(np.asarray(msg.p).reshape(3, 4)[:, :3], intr.K)
    back = M.camera_info_from_msg(msg, name="cam0")
    assert back == intr


def test_camera_info_short_distortion_is_zero_padded():
    msg = M.camera_info_to_msg(Intrinsics.create(640, 480, 500.0), 0.0, "c", T)
    msg.d = T.float64_array([0.1, 0.2])
    back = M.camera_info_from_msg(cdr(msg))
    np.testing.assert_array_equal(back.D, [0.1, 0.2, 0.0, 0.0, 0.0])


def test_uncalibrated_camera_info_is_rejected():
    msg = T.new("sensor_msgs/msg/CameraInfo", width=640, height=480, distortion_model="plumb_bob")
    with pytest.raises(M.MessageError, match="k: focal lengths"):
        M.camera_info_from_msg(cdr(msg))


def test_unknown_distortion_model_is_named():
    msg = M.camera_info_to_msg(Intrinsics.create(640, 480, 500.0), 0.0, "c", T)
    msg.distortion_model = "kannala_brandt"
    with pytest.raises(M.MessageError, match="kannala_brandt"):
        M.camera_info_from_msg(msg)


# --------------------------------------------------------------------------- point clouds


def test_detections_round_trip_with_contract_layout():
    det = Detections([[10.25, 20.5], [639.75, 0.125]], [4.0, 9.0], [120.0, 33.5])
    msg = cdr(M.detections_to_msg(DetectionFrame("cam2", 7.5, det), "cam2_optical", T))
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("u", 0, 7, 1), ("v", 4, 7, 1), ("area", 8, 7, 1), ("intensity", 12, 7, 1)
    ]  # fmt: skip
    assert (msg.point_step, msg.row_step, msg.height, msg.width, msg.is_dense) == (
        16,
        32,
        1,
        2,
        True,
    )
    back = M.detections_from_msg(msg, "cam2")
    assert back.camera == "cam2" and back.stamp == 7.5
    np.testing.assert_array_equal(back.uv, det.uv)  # these values are exact in float32
    np.testing.assert_array_equal(back.detections.area, det.area)
    np.testing.assert_array_equal(back.detections.intensity, det.intensity)


def test_empty_detections_round_trip():
    msg = cdr(M.detections_to_msg(DetectionFrame("cam0", 1.0), "cam0_optical", T))
    assert msg.width == 0 and len(M.detections_from_msg(msg, "cam0")) == 0


def test_pointcloud_decoding_honours_offsets_padding_types_and_row_step():
    # A foreign layout: float64 v first, padding, an extra field, float32 u, row padding.
    dt = np.dtype(
        {
            "names": ["v", "ring", "u"],
            "formats": ["<f8", "<u2", "<f4"],
            "offsets": [0, 8, 12],
            "itemsize": 20,
        }
    )
    pts = np.zeros(6, dt)
    pts["u"] = np.arange(6) + 0.5
    pts["v"] = np.arange(6) * 2.0 + 0.25
    rows = np.zeros((2, 3 * 20 + 4), np.uint8)  # 2 rows of 3 points, 4 padding bytes per row
    rows[:, :60] = pts.view(np.uint8).reshape(2, 60)
    fields = [
        T.new("sensor_msgs/msg/PointField", name="v", offset=0, datatype=8, count=1),
        T.new("sensor_msgs/msg/PointField", name="ring", offset=8, datatype=4, count=1),
        T.new("sensor_msgs/msg/PointField", name="u", offset=12, datatype=7, count=1),
    ]
    msg = T.new(
        "sensor_msgs/msg/PointCloud2", header=M.header_to_msg(1.0, "cam0_optical", T), height=2, width=3,
        fields=fields, is_bigendian=False, point_step=20, row_step=64, data=T.uint8_array(rows), is_dense=True,
    )  # fmt: skip
    frame = M.detections_from_msg(cdr(msg), "cam0")
    np.testing.assert_array_equal(frame.uv[:, 0], pts["u"])
    np.testing.assert_array_equal(frame.uv[:, 1], pts["v"])
    np.testing.assert_array_equal(frame.detections.area, np.ones(6))  # absent -> default


def test_big_endian_pointcloud_decodes():
    msg = M.detections_to_msg(
        DetectionFrame("c", 0.0, Detections([[1.5, 2.5]], [3.0], [4.0])), "c", T
    )
    msg.data = T.uint8_array(np.array([[1.5, 2.5, 3.0, 4.0]], ">f4"))
    msg.is_bigendian = True
    np.testing.assert_array_equal(M.detections_from_msg(cdr(msg), "c").uv, [[1.5, 2.5]])


def test_missing_pointcloud_field_is_named():
    obs = Observations(1.0, [0], [1], [[1.0, 2.0]])
    msg = M.observations_to_msg(obs, T)
    msg.fields = [f for f in msg.fields if f.name != "camera"]
    with pytest.raises(M.MessageError, match="/uav/observations: no field 'camera'"):
        M.observations_from_msg(msg)


def test_corrupt_point_step_is_a_size_error_not_a_numpy_error():
    # point_step 2**32 - 1 used to reach np.dtype ("integer won't fit into a C int").
    msg = M.detections_to_msg(DetectionFrame("c", 1.0, Detections([[1.0, 2.0]], [1], [1])), "c", T)
    msg.point_step = 2**32 - 1
    with pytest.raises(M.MessageError, match="/c/detections: data has 16 bytes, too few"):
        M.detections_from_msg(cdr(msg), "c")


def test_detection_rows_with_a_non_finite_value_in_any_field_are_dropped():
    cols = {"u": [1.0, 2.0, np.nan, 4.0], "v": [1.0, 2.0, 3.0, 4.0],
            "area": [1.0, np.nan, 1.0, 1.0], "intensity": [5.0, 5.0, 5.0, np.inf]}  # fmt: skip
    frame = M.detections_from_msg(cdr(M.pointcloud_to_msg(1.0, "c", cols, T)), "c")
    np.testing.assert_array_equal(frame.uv, [[1.0, 1.0]])


def test_observation_rows_with_unusable_group_or_camera_are_dropped_without_a_warning():
    # NaN or 1e30 in an integer column used to be cast with a RuntimeWarning into garbage.
    cols = {"group": [0.0, np.nan, 1e30, 1.0], "camera": [1.0, 0.0, 0.0, -np.inf],
            "u": [5.0, 6.0, 7.0, 8.0], "v": [1.0, 2.0, 3.0, 4.0]}  # fmt: skip
    msg = cdr(M.pointcloud_to_msg(2.0, "map", cols, T))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        obs = M.observations_from_msg(msg)
    assert (obs.group.tolist(), obs.camera.tolist(), obs.uv.tolist()) == ([0], [1], [[5.0, 1.0]])


def test_track_rows_with_a_non_finite_value_or_an_id_beyond_int64_are_dropped():
    # A NaN id raised ValueError, an inf id OverflowError, out of tracks_from_msg.
    cols = {"x": [1.0, 2.0, 3.0, np.nan], "y": [0.0] * 4, "z": [0.0] * 4,
            "id": [np.nan, np.inf, 7.0, 8.0]}  # fmt: skip
    tracks = M.tracks_from_msg(cdr(M.pointcloud_to_msg(2.0, "map", cols, T)), "/truth")
    assert [(t.track_id, t.position[0]) for t in tracks.tracks] == [(7, 3.0)]
    cols["id"] = [7.0, 2.0**63, -(2.0**64), 8.0]
    tracks = M.tracks_from_msg(cdr(M.pointcloud_to_msg(2.0, "map", cols, T)), "/truth")
    assert [t.track_id for t in tracks.tracks] == [7]


def test_observations_round_trip():
    obs = Observations(3.5, [0, 0, 1, 1, 1], [0, 2, 0, 1, 3], np.arange(10.0).reshape(5, 2) + 0.5)
    back = M.observations_from_msg(cdr(M.observations_to_msg(obs, T)))
    assert back.stamp == 3.5
    np.testing.assert_array_equal(back.group, obs.group)
    np.testing.assert_array_equal(back.camera, obs.camera)
    np.testing.assert_array_equal(back.uv, obs.uv)


def test_tracks_round_trip_keeps_position_velocity_sigma_and_id():
    a, b = track(3), track(17, pos=(-120.0, 300.0, 80.0), sigma=1.0)
    tentative = TrackEstimate(12.25, 99, (0, 0, 0), (0, 0, 0), np.eye(6), confirmed=False)
    msg = cdr(M.tracks_to_msg(TrackSet(12.25, (a, b, tentative)), T))
    assert [f.name for f in msg.fields] == list(M.TRACK_FIELDS) and msg.header.frame_id == "map"
    back = M.tracks_from_msg(msg)
    assert [t.track_id for t in back.tracks] == [3, 17]  # tentative left out
    for got, want in zip(back.tracks, (a, b)):
        # float32 keeps ~7 significant digits: 1e-7 relative of a few hundred metres
        np.testing.assert_allclose(got.position, want.position, rtol=1e-7, atol=1e-5)
        np.testing.assert_allclose(got.velocity, want.velocity, rtol=1e-7, atol=1e-6)
        assert got.sigma == pytest.approx(want.sigma, rel=1e-6)


# Track ids grow with every tentative track; float32 holds integers exactly only up
# to 2**24, so these neighbours are the first pair a float32 id field would merge.
BIG_IDS = [2**24, 2**24 + 1, 2**31 + 7, 2**32 - 1]


def old_float32_cloud(stamp, columns):
    """A cloud as the first releases wrote every layout: each field FLOAT32, 4 bytes apart."""
    names = list(columns)
    table = np.column_stack([np.asarray(columns[n], "<f4") for n in names])
    fields = [T.new("sensor_msgs/msg/PointField", name=n, offset=4 * i, datatype=7, count=1)
              for i, n in enumerate(names)]  # fmt: skip
    return T.new(
        "sensor_msgs/msg/PointCloud2", header=M.header_to_msg(stamp, "map", T), height=1,
        width=table.shape[0], fields=fields, is_bigendian=False, point_step=4 * len(names),
        row_step=4 * len(names) * table.shape[0], data=T.uint8_array(table), is_dense=True,
    )  # fmt: skip


def test_observation_and_track_layouts_keep_the_contract_field_names_and_order():
    obs = cdr(M.observations_to_msg(Observations(1.0, [0], [1], [[1.0, 2.0]]), T))
    tracks = cdr(M.tracks_to_msg(TrackSet(1.0, (track(),)), T))
    assert [f.name for f in obs.fields] == ["group", "camera", "u", "v"]
    assert [f.name for f in tracks.fields] == ["x", "y", "z", "vx", "vy", "vz", "sigma", "id"]


def test_observation_group_and_camera_are_uint32_fields():
    obs = Observations(1.0, [0, 1], [2, 0], [[1.0, 2.0], [3.0, 4.0]])
    msg = cdr(M.observations_to_msg(obs, T))
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("group", 0, 6, 1), ("camera", 4, 6, 1), ("u", 8, 7, 1), ("v", 12, 7, 1)
    ]  # fmt: skip
    assert (msg.point_step, msg.row_step, msg.width, msg.is_dense, len(msg.data)) == (16, 32, 2, True, 32)  # fmt: skip


def test_track_id_is_a_uint32_field_after_the_float32_state():
    msg = cdr(M.tracks_to_msg(TrackSet(1.0, (track(3), track(4))), T))
    float32_state = [(4 * i, 7, 1) for i in range(7)]
    assert [(f.offset, f.datatype, f.count) for f in msg.fields] == float32_state + [(28, 6, 1)]
    assert (msg.point_step, msg.row_step, msg.width, msg.is_dense, len(msg.data)) == (32, 64, 2, True, 64)  # fmt: skip


def test_track_ids_beyond_float32_precision_survive_the_round_trip():
    ts = TrackSet(1.0, tuple(track(i) for i in BIG_IDS))
    back = M.tracks_from_msg(cdr(M.tracks_to_msg(ts, T)))
    assert [t.track_id for t in back.tracks] == BIG_IDS


def test_observation_groups_and_cameras_beyond_float32_precision_survive_the_round_trip():
    obs = Observations(2.0, BIG_IDS, BIG_IDS[::-1], np.zeros((4, 2)))
    back = M.observations_from_msg(cdr(M.observations_to_msg(obs, T)))
    assert back.group.tolist() == BIG_IDS and back.camera.tolist() == BIG_IDS[::-1]


@pytest.mark.parametrize("tid", [-1, 2**32])
def test_a_track_id_outside_uint32_is_refused_not_wrapped(tid):
    with pytest.raises(M.MessageError, match=f"field id: {tid} does not fit uint32"):
        M.tracks_to_msg(TrackSet(1.0, (track(tid),)), T)


def test_a_negative_observation_group_is_refused_not_wrapped():
    with pytest.raises(M.MessageError, match="field group: -1 does not fit uint32"):
        M.observations_to_msg(Observations(1.0, [-1], [0], [[1.0, 2.0]]), T)


def test_an_old_all_float32_tracks_cloud_still_reads():
    cols = {"x": [1.5, -2.0], "y": [2.5, 0.0], "z": [30.0, 40.0], "vx": [0.5, 0.0],
            "vy": [0.0, 0.0], "vz": [0.0, -1.0], "sigma": [0.25, 0.5], "id": [7.0, 2.0**24]}  # fmt: skip
    back = M.tracks_from_msg(cdr(old_float32_cloud(4.0, cols)), "/ground_truth/tracks")
    assert [t.track_id for t in back.tracks] == [7, 2**24]
    np.testing.assert_array_equal(
        [t.position for t in back.tracks], [[1.5, 2.5, 30.0], [-2.0, 0.0, 40.0]]
    )
    np.testing.assert_array_equal([t.velocity for t in back.tracks], [[0.5, 0, 0], [0, 0, -1.0]])
    assert [t.sigma for t in back.tracks] == [0.25, 0.5]


def test_an_old_all_float32_observations_cloud_still_reads():
    cols = {"group": [0.0, 0.0, 1.0], "camera": [0.0, 3.0, 1.0],
            "u": [1.5, 2.5, 3.5], "v": [4.0, 5.0, 6.0]}  # fmt: skip
    back = M.observations_from_msg(cdr(old_float32_cloud(4.0, cols)))
    assert (back.group.tolist(), back.camera.tolist()) == ([0, 0, 1], [0, 3, 1])
    np.testing.assert_array_equal(back.uv, [[1.5, 4.0], [2.5, 5.0], [3.5, 6.0]])


def test_truth_bags_recorded_with_float32_and_with_uint32_ids_both_load(tmp_path):
    # evaluate's truth loader on real rosbag2 files: an old all-float32 cloud (ids
    # exact in float32) and a new one whose id float32 could not hold.
    from uav_camera_array.bagio import BagWriter
    from uav_camera_array.commands.evaluate import load_truth

    old = old_float32_cloud(
        7.0, {"x": [1.0, 2.0], "y": [0.0] * 2, "z": [0.0] * 2, "id": [4.0, 2.0**24]}
    )
    new = M.tracks_to_msg(TrackSet(7.0, (track(4, stamp=7.0), track(2**24 + 1, stamp=7.0))), T)
    for name, msg, ids in (("old", old, [4, 2**24]), ("new", new, [4, 2**24 + 1])):
        with BagWriter(tmp_path / name) as bag:
            bag.add_topic("/ground_truth/tracks", "sensor_msgs/msg/PointCloud2")
            bag.write("/ground_truth/tracks", msg, 7.0)
        assert load_truth(tmp_path / name)["track_id"].tolist() == ids, name


def test_track_ids_from_a_tracks_cloud_reach_the_tracks_csv_exactly(tmp_path):
    # replay writes tracks.csv from what tracks_from_msg gives back of /uav/tracks.
    from uav_camera_array.csvio import TrackWriter, read_tracks

    back = M.tracks_from_msg(cdr(M.tracks_to_msg(TrackSet(1.0, tuple(map(track, BIG_IDS))), T)))
    with TrackWriter(tmp_path / "tracks.csv") as w:
        w.write(back)
    assert [t.track_id for ts in read_tracks(tmp_path / "tracks.csv") for t in ts.tracks] == BIG_IDS


# --------------------------------------------------------------------------- poses


def test_pose_has_track_position_and_identity_orientation():
    msg = cdr(M.pose_to_msg(track(), T))
    p, q = msg.pose.position, msg.pose.orientation
    assert (p.x, p.y, p.z) == (10.0, -4.0, 55.0) and (q.x, q.y, q.z, q.w) == (0, 0, 0, 1)
    assert msg.header.frame_id == "map" and M.stamp_from_msg(msg.header) == 12.25


def test_pose_covariance_is_row_major_with_unknown_orientation():
    t = track()
    cov = np.asarray(cdr(M.pose_cov_to_msg(t, T)).pose.covariance).reshape(6, 6)
    np.testing.assert_array_equal(cov[:3, :3], t.covariance[:3, :3])
    np.testing.assert_array_equal(cov[3:, 3:], np.eye(3) * M.UNKNOWN_VARIANCE)
    np.testing.assert_array_equal(cov[:3, 3:], 0)


def test_odometry_round_trips_to_a_track_estimate():
    t = track()
    msg = cdr(M.odometry_to_msg(t, T, child_frame_id="uav"))
    assert msg.child_frame_id == "uav"
    v = msg.twist.twist.linear
    assert (v.x, v.y, v.z) == (1.0, 2.0, -0.5)
    back = M.odometry_from_msg(msg, track_id=3)
    np.testing.assert_array_equal(back.position, t.position)
    np.testing.assert_array_equal(back.velocity, t.velocity)
    np.testing.assert_array_equal(back.covariance, t.covariance)
    assert back.stamp == t.stamp and back.track_id == 3


# --------------------------------------------------------------------------- markers, diagnostics, tf


def test_markers_start_with_deleteall_then_sphere_text_arrow_per_track():
    ts = TrackSet(5.0, (track(1), track(2, pos=(0.0, 0.0, 30.0))))
    msg = cdr(M.markers_to_msg(ts, T))
    assert msg.markers[0].action == 3  # DELETEALL
    body = msg.markers[1:]
    assert [(m.ns, m.id, m.type) for m in body] == [
        ("tracks", 1, 2), ("track_ids", 1, 9), ("velocity", 1, 0),
        ("tracks", 2, 2), ("track_ids", 2, 9), ("velocity", 2, 0),
    ]  # fmt: skip
    arrow = body[2]
    tail, tip = arrow.points
    assert (tip.x - tail.x, tip.y - tail.y, tip.z - tail.z) == (1.0, 2.0, -0.5)  # 1 s of velocity
    assert body[1].text == "1"


def test_markers_of_no_tracks_only_clear_the_display():
    msg = cdr(M.markers_to_msg(TrackSet(1.0), T))
    assert len(msg.markers) == 1 and msg.markers[0].action == 3


def test_diagnostics_round_trip_levels_and_values():
    statuses = [
        {
            "name": "detector: cam0",
            "level": "WARN",
            "message": "slow",
            "hardware_id": "cam0",
            "values": {"fps": 29.5},
        },
        {"name": "tracker", "level": 0, "values": {"tracks": 2}},
    ]
    back = M.diagnostics_from_msg(cdr(M.diagnostics_to_msg(statuses, 4.0, T)))
    assert back[0] == {"name": "detector: cam0", "level": 1, "message": "slow", "hardware_id": "cam0",
                       "values": {"fps": "29.5"}}  # fmt: skip
    assert back[1]["level"] == 0 and back[1]["values"] == {"tracks": "2"}


def test_diagnostics_bad_level_is_named():
    with pytest.raises(M.MessageError, match="'tracker': level 'LOUD'"):
        M.diagnostics_to_msg([{"name": "tracker", "level": "LOUD"}], 0.0, T)


@pytest.mark.parametrize(
    "level,error", [(b"\x07", "level 7 is not 0..3"), (b"", "level b'' is not one byte")]
)
def test_diagnostics_level_as_rclpy_bytes_is_range_checked(level, error):
    # rclpy hands byte fields over as bytes; b"\x07" came back as level 7 and b""
    # raised IndexError, while the int 7 was already refused.
    class Status:
        name, message, hardware_id, values = "cam0", "", "", []

    Status.level = level

    class Array:
        status = [Status()]

    with pytest.raises(M.MessageError, match=f"'cam0': {error}"):
        M.diagnostics_from_msg(Array())
    Status.level = b"\x02"
    assert M.diagnostics_from_msg(Array())[0]["level"] == 2


class _Rig:
    def __init__(self, cams):
        self._cams = cams
        self.names = list(cams)

    def __getitem__(self, name):
        return self._cams[name]


class _Cam:
    def __init__(self, pose):
        self.pose = pose


def test_static_transforms_put_each_optical_frame_where_the_camera_is():
    pose = Pose.look_at(np.array([10.0, -5.0, 1.5]), np.array([10.0, 200.0, 40.0]))
    rig = _Rig({"cam0": _Cam(pose)})
    (tf,) = [cdr(m) for m in M.static_transforms(rig, 0.0, T)]
    assert (tf.header.frame_id, tf.child_frame_id) == ("map", "cam0_optical")
    tr, q = tf.transform.translation, tf.transform.rotation
    assert (tr.x, tr.y, tr.z) == (10.0, -5.0, 1.5)
    back = Pose.from_quaternion((tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w))
    # tf semantics: R maps optical axes into the world; optical z points at the target
    np.testing.assert_allclose(back.rotation, pose.rotation, atol=1e-12)
    msg = cdr(M.tf_message([tf], T))
    assert msg.transforms[0].child_frame_id == "cam0_optical"


# --------------------------------------------------------------------------- bindings


def test_rosbags_types_fill_unspecified_fields_with_ros_defaults():
    msg = T.new("sensor_msgs/msg/CameraInfo")
    assert msg.width == 0 and msg.distortion_model == "" and np.asarray(msg.k).shape == (9,)
    cdr(msg)  # a defaulted message is serialisable


def test_rosbags_types_reject_unknown_types_and_fields():
    with pytest.raises(M.MessageError, match="no field colour"):
        T.new("std_msgs/msg/ColorRGBA", colour=1)
    with pytest.raises(M.MessageError, match="foo_msgs/msg/Bar"):
        T.new("foo_msgs/msg/Bar")


def test_rclpy_types_convert_arrays_the_way_rclpy_setters_take_them():
    R = M.rclpy_types()
    data = R.uint8_array(np.arange(5, dtype=np.uint8))
    assert isinstance(data, array.array) and data.typecode == "B" and list(data) == [0, 1, 2, 3, 4]
    assert R.byte(2) == b"\x02"
    k = R.float64_array(np.eye(3))
    assert k == [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0] and all(type(x) is float for x in k)


def test_rclpy_types_without_ros_name_the_missing_package():
    # rclpy is absent on this machine; on a ROS machine the import succeeds
    try:
        import sensor_msgs.msg  # noqa: F401
    except ImportError:
        with pytest.raises(M.MessageError, match="sensor_msgs/msg/Image: cannot import"):
            M.rclpy_types().new("sensor_msgs/msg/Image")
    else:
        assert M.rclpy_types().new("sensor_msgs/msg/Image").encoding == ""
