"""calib/<camera>.yaml (ROS camera_info) and calib/extrinsics.yaml: the layouts ROS tools
write load unchanged, round trips are exact, and every bad input is one line naming the
file and the field."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from uav_camera_array import geometry
from uav_camera_array.calibration import (
    CalibrationError,
    Rig,
    load_camera_info,
    load_extrinsics,
    load_rig,
    save_camera_info,
    save_extrinsics,
    save_rig,
)
from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.errors import UserError

# The layout of image_pipeline's camera_calibration (calibrator.py, lryaml): numpy
# array2string rows wrapped over lines, distortion as "%8f".
CAMERACALIBRATOR_YAML = """\
image_width: 2048
image_height: 2048
camera_name: cam0
camera_matrix:
  rows: 3
  cols: 3
  data: [6358.41   ,    0.     , 1027.36   ,
            0.     , 6359.87   , 1019.82   ,
            0.     ,    0.     ,    1.     ]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.041200, 0.213700, 0.000130, -0.000210, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1., 0., 0.,
         0., 1., 0.,
         0., 0., 1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [6321.2998 ,    0.     , 1026.71985,    0.     ,
            0.     , 6334.8564 , 1019.5741 ,    0.     ,
            0.     ,    0.     ,    1.     ,    0.     ]
"""

# The layout camera_calibration_parsers (yaml-cpp emitter, parse_yml.cpp) writes:
# integers where the double is integral, fisheye as "equidistant".
PARSERS_YAML = """\
image_width: 1280
image_height: 960
camera_name: sky_fisheye
camera_matrix:
  rows: 3
  cols: 3
  data: [412.5, 0, 639.5, 0, 412.25, 479.5, 0, 0, 1]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [0.0213, -0.0047, 0.00061, -5.3e-05]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [412.5, 0, 639.5, 0, 0, 412.25, 479.5, 0, 0, 0, 1, 0]
"""


def write(path, text):
    path.write_text(text)
    return path


def one_line_error(exc_info, path) -> str:
    msg = str(exc_info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path))
    assert isinstance(exc_info.value, UserError)
    return msg


def intrinsics(model: str, name: str = "cam0") -> Intrinsics:
    D = {
        "plumb_bob": [-0.0412, 0.2137, 1.3e-4, -2.1e-4, 1 / 3],
        "rational_polynomial": [0.4, -0.1, 1e-3, -6e-4, 0.02, 0.7, -0.05, 1.234567890123e-17],
        "equidistant": [0.0213, -0.0047, 0.00061, -5.3e-05],
    }[model]
    K = np.array(
        [[6358.412345678901, 0.25, 1027.36], [0.0, 6359.87, 1019.8200000000001], [0, 0, 1]]
    )
    return Intrinsics(2048, 1536, K, model, np.array(D), name)


def small_rig() -> Rig:
    names = ["cam2", "cam0", "cam1"]  # not alphabetical: the file order is the rig order
    cams = []
    for i, name in enumerate(names):
        pose = Pose.look_at([-10.0 + 10.0 * i, 0.1 * i, 1.5], [0.0, -400.0, 28.0])
        model = ("plumb_bob", "rational_polynomial", "equidistant")[i]
        cams.append(Camera(name, intrinsics(model, name), pose))
    return Rig(cams, "map")


# ------------------------------------------------------------ reading ROS files


def test_reads_what_cameracalibrator_writes(tmp_path):
    intr = load_camera_info(write(tmp_path / "cam0.yaml", CAMERACALIBRATOR_YAML))
    assert (intr.width, intr.height, intr.model, intr.name) == (2048, 2048, "plumb_bob", "cam0")
    np.testing.assert_array_equal(intr.K, [[6358.41, 0, 1027.36], [0, 6359.87, 1019.82], [0, 0, 1]])
    np.testing.assert_array_equal(intr.D, [-0.0412, 0.2137, 0.00013, -0.00021, 0.0])


def test_reads_what_camera_calibration_parsers_writes(tmp_path):
    intr = load_camera_info(write(tmp_path / "sky.yaml", PARSERS_YAML))
    assert (intr.width, intr.height, intr.model) == (1280, 960, "equidistant")
    assert intr.name == "sky_fisheye"
    np.testing.assert_array_equal(intr.D, [0.0213, -0.0047, 0.00061, -5.3e-05])


def test_older_fisheye_name_reads_as_equidistant(tmp_path):
    text = PARSERS_YAML.replace("distortion_model: equidistant", "distortion_model: fisheye")
    assert load_camera_info(write(tmp_path / "sky.yaml", text)).model == "equidistant"


def test_missing_distortion_model_means_plumb_bob_as_in_camera_calibration_parsers(tmp_path):
    text = CAMERACALIBRATOR_YAML.replace("distortion_model: plumb_bob\n", "")
    assert load_camera_info(write(tmp_path / "cam0.yaml", text)).model == "plumb_bob"


def test_camera_name_defaults_to_the_file_stem(tmp_path):
    text = CAMERACALIBRATOR_YAML.replace("camera_name: cam0\n", "")
    assert load_camera_info(write(tmp_path / "cam7.yaml", text)).name == "cam7"


# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_camera_info_round_trip_is_exact(tmp_path, model):
    intr = intrinsics(model)
    save_camera_info(tmp_path / "cam0.yaml", intr)
    assert load_camera_info(tmp_path / "cam0.yaml") == intr


def test_written_camera_info_has_the_ros_layout(tmp_path):
    save_camera_info(tmp_path / "cam0.yaml", intrinsics("rational_polynomial"))
    doc = yaml.safe_load((tmp_path / "cam0.yaml").read_text())
    assert list(doc) == [
        "image_width",
        "image_height",
        "camera_name",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
        "rectification_matrix",
        "projection_matrix",
    ]
    assert (
        doc["distortion_coefficients"]["rows"] == 1 and doc["distortion_coefficients"]["cols"] == 8
    )
    assert all(isinstance(x, float) for x in doc["distortion_coefficients"]["data"])  # 1.2e-17 too
    assert (
        doc["projection_matrix"]["data"][3] == 0.0 and len(doc["projection_matrix"]["data"]) == 12
    )


def test_extrinsics_read_write_read_is_exact(tmp_path):
    q = np.array([-0.008556631, 0.683271345, -0.730057167, 0.009142532])  # |q| = 1 - 3e-10
    text = f"frame_id: map\ncameras:\n  cam0:\n    position: [-10.02, 0.0, 1.48]\n    orientation: {q.tolist()}\n"
    _, first = load_extrinsics(write(tmp_path / "a.yaml", text))
    save_extrinsics(tmp_path / "b.yaml", first)
    _, second = load_extrinsics(tmp_path / "b.yaml")
    assert second["cam0"] == first["cam0"]
    np.testing.assert_array_equal(second["cam0"].quaternion(), first["cam0"].quaternion())


def test_extrinsics_round_trip_of_computed_poses_is_exact_to_rounding(tmp_path):
    rig = small_rig()
    poses = {c.name: c.pose for c in rig}
    save_extrinsics(tmp_path / "extrinsics.yaml", poses)
    frame, back = load_extrinsics(tmp_path / "extrinsics.yaml")
    assert frame == "map" and list(back) == ["cam2", "cam0", "cam1"]
    for name, pose in poses.items():
        np.testing.assert_array_equal(back[name].position, pose.position)
        np.testing.assert_allclose(
            back[name].rotation, pose.rotation, rtol=0, atol=2e-15
        )  # a few float64 roundings


def test_rig_round_trip_keeps_order_models_and_poses(tmp_path):
    rig = small_rig()
    save_rig(tmp_path, rig)
    back = load_rig(tmp_path)
    assert back.names == ("cam2", "cam0", "cam1")
    for a, b in zip(rig, back):
        assert a.intrinsics == b.intrinsics
        np.testing.assert_allclose(
            b.pose.rotation, a.pose.rotation, rtol=0, atol=2e-15
        )  # a few float64 roundings
    save_rig(tmp_path / "again", back)
    again = load_rig(tmp_path / "again")
    assert all(a == b for a, b in zip(back, again))


def test_example_calibration_is_the_nir_landing_rig(repo_root):
    rig = load_rig(repo_root / "calib")
    assert rig.names == ("cam0", "cam1", "cam2", "cam3") and rig.frame_id == "map"
    for cam in rig:
        # 35 mm / 5.5 um = 6363.6 px on a 2048 x 2048 sensor
        assert cam.focal_px == pytest.approx(35e-3 / 5.5e-6, rel=2e-3)
        assert (cam.intrinsics.width, cam.intrinsics.height) == (2048, 2048)
        # every camera sees the glide-path aim point near its image centre
        uv = cam.project(np.array([[0.0, -400.0, 28.0]]))
        assert cam.in_image(uv, margin=900).all()
    assert rig.baselines()[0, 1] == pytest.approx(20.03, abs=0.01)


# ---------------------------------------------------------------- Rig


def test_rig_indexes_cameras_by_name_and_position():
    rig = small_rig()
    assert len(rig) == 3 and rig.index("cam0") == 1 and rig["cam0"] is rig[1]
    assert "cam1" in rig and "cam9" not in rig
    assert rig.select(["cam1", "cam2"]).names == ("cam1", "cam2")
    with pytest.raises(
        CalibrationError, match=r"no camera 'cam9' \(calibrated: cam2, cam0, cam1\)"
    ):
        rig.index("cam9")


def test_image_size_disagreeing_with_the_stream_is_named(tmp_path):
    save_rig(tmp_path, small_rig())
    rig = load_rig(tmp_path)
    rig.check_image_size("cam0", 2048, 1536)
    with pytest.raises(CalibrationError) as exc:
        rig.check_image_size("cam0", 1920, 1080)
    msg = one_line_error(exc, tmp_path / "cam0.yaml")
    assert "2048x1536 calibrated" in msg and "1920x1080" in msg


# ----------------------------------------------------------- bad camera_info


def _mutate(doc, key_path, value):
    node = doc
    keys = key_path.split(".")
    for k in keys[:-1]:
        node = node[k]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value


BAD_CAMERA_INFO = [
    ("image_width", KeyError, "image_width: missing"),
    ("camera_matrix", KeyError, "camera_matrix: missing"),
    ("distortion_coefficients", KeyError, "distortion_coefficients: missing"),
    ("camera_matrix.data", [6358.41, 0, 1027.36, 0, 6359.87, 1019.82, 0, 0], "camera_matrix.data: expected 9 numbers, got 8"),
    ("camera_matrix.rows", 2, "camera_matrix: expected 3x3, got 2x3"),
    ("camera_matrix.cols", KeyError, "camera_matrix.cols: missing"),
    ("distortion_coefficients.data", [0.1, 0.0, 0.0, 0.0], "distortion_coefficients.data: expected 5 numbers, got 4"),
    ("projection_matrix.cols", 3, "projection_matrix: expected 3x4, got 3x3"),
    ("rectification_matrix.data", [1, 0, 0, 0, 1, 0, 0, 0], "rectification_matrix.data: expected 9 numbers, got 8"),
    ("camera_matrix.data", [float("nan"), 0, 1027.36, 0, 6359.87, 1019.82, 0, 0, 1], r"camera_matrix.data\[0\]: non-finite number nan"),
    ("distortion_coefficients.data", [0.1, float("inf"), 0, 0, 0], r"distortion_coefficients.data\[1\]: non-finite"),
    ("distortion_coefficients.data", [0.1, "k2", 0, 0, 0], r"distortion_coefficients.data\[1\]: expected a number, got 'k2'"),
    ("distortion_model", "kannala_brandt", "distortion_model: unknown model 'kannala_brandt'"),
    ("distortion_model", "rational_polynomial", "model rational_polynomial takes 8 coefficients, got 5"),
    ("image_height", 20.5, "image_height: expected an integer, got 20.5"),
    ("image_height", -4, "must be positive"),
    ("camera_matrix.data", [6358.41, 0, 1027.36, 0, 6359.87, 1019.82, 0, 1, 1], r"camera_matrix.data: expected \[fx, s, cx, 0, fy, cy, 0, 0, 1\]"),
]  # fmt: skip


@pytest.mark.parametrize(("field", "value", "message"), BAD_CAMERA_INFO)
def test_bad_camera_info_names_file_and_field(tmp_path, field, value, message):
    doc = yaml.safe_load(CAMERACALIBRATOR_YAML)
    _mutate(doc, field, value)
    path = write(tmp_path / "cam0.yaml", yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(CalibrationError, match=message) as exc:
        load_camera_info(path)
    one_line_error(exc, path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("image_width: [1, 2\n", "not valid YAML"),
        ("- just\n- a list\n", "expected a camera_info mapping"),
        ("image_width: 1\nimage_width: 2\n", "duplicate key 'image_width'"),
    ],
)
def test_unparsable_camera_info_names_the_file(tmp_path, text, message):
    path = write(tmp_path / "cam0.yaml", text)
    with pytest.raises(CalibrationError, match=message) as exc:
        load_camera_info(path)
    one_line_error(exc, path)


def test_missing_camera_info_file_is_named(tmp_path):
    with pytest.raises(CalibrationError, match="no such file") as exc:
        load_camera_info(tmp_path / "nope.yaml")
    one_line_error(exc, tmp_path / "nope.yaml")


# ------------------------------------------------------------ bad extrinsics

GOOD_EXTRINSICS = {
    "frame_id": "map",
    "cameras": {
        "cam0": {"position": [-10.0, 0.0, 1.5], "orientation": [0.0, 0.70710678, -0.70710678, 0.0]}
    },
}

BAD_EXTRINSICS = [
    ("cameras", KeyError, "cameras: missing"),
    ("cameras.cam0.position", KeyError, "cameras.cam0: position: missing"),
    ("cameras.cam0.orientation", KeyError, "cameras.cam0: orientation: missing"),
    ("cameras.cam0.position", [1.0, 2.0], "cameras.cam0.position: expected 3 numbers, got 2"),
    ("cameras.cam0.orientation", [0.0, 0.0, 1.0], "cameras.cam0.orientation: expected 4 numbers, got 3"),
    ("cameras.cam0.position", [1.0, float("nan"), 2.0], r"cameras.cam0.position\[1\]: non-finite"),
    ("cameras.cam0.orientation", [0.0, 0.0, 0.0, 1.002], "quaternion .* has length 1.002, expected 1"),
    ("cameras.cam0.orientation", [0.0, 0.0, 0.0, 0.0], "quaternion .* has length 0"),
    ("cameras.cam0.orientation", [0.5, 0.5, 0.5, 0.5, 0.0], "expected 4 numbers, got 5"),
    ("frame_id", 7, "frame_id: expected a frame name"),
    ("cameras", {}, "cameras: expected a mapping of camera names"),
]  # fmt: skip


@pytest.mark.parametrize(("field", "value", "message"), BAD_EXTRINSICS)
def test_bad_extrinsics_name_file_and_field(tmp_path, field, value, message):
    doc = yaml.safe_load(yaml.safe_dump(GOOD_EXTRINSICS))
    _mutate(doc, field, value)
    path = write(tmp_path / "extrinsics.yaml", yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(CalibrationError, match=message) as exc:
        load_extrinsics(path)
    one_line_error(exc, path)


def test_quaternion_near_unit_length_is_normalised(tmp_path):
    doc = yaml.safe_load(yaml.safe_dump(GOOD_EXTRINSICS))
    doc["cameras"]["cam0"]["orientation"] = [0.0, 0.0, 0.0, 1.0009]
    _, poses = load_extrinsics(write(tmp_path / "extrinsics.yaml", yaml.safe_dump(doc)))
    assert geometry.is_rotation(poses["cam0"].rotation, tol=1e-15)
    np.testing.assert_allclose(poses["cam0"].quaternion(), [0, 0, 0, 1], atol=1e-16)


def test_a_camera_listed_twice_in_extrinsics_is_an_error(tmp_path):
    text = "cameras:\n  cam0: {position: [0, 0, 0], orientation: [0, 0, 0, 1]}\n  cam0: {position: [1, 0, 0], orientation: [0, 0, 0, 1]}\n"
    path = write(tmp_path / "extrinsics.yaml", text)
    with pytest.raises(CalibrationError, match="duplicate key 'cam0'") as exc:
        load_extrinsics(path)
    one_line_error(exc, path)


# ------------------------------------------------------------- bad folders


def test_camera_in_extrinsics_without_intrinsics_file(tmp_path):
    save_rig(tmp_path, small_rig())
    (tmp_path / "cam0.yaml").unlink()
    with pytest.raises(
        CalibrationError, match=r"cameras.cam0: no intrinsics file .*cam0.yaml"
    ) as exc:
        load_rig(tmp_path)
    one_line_error(exc, tmp_path / "extrinsics.yaml")


def test_intrinsics_file_without_extrinsics_entry(tmp_path):
    save_rig(tmp_path, small_rig())
    save_camera_info(tmp_path / "cam9.yaml", intrinsics("plumb_bob", "cam9"))
    with pytest.raises(
        CalibrationError, match=r"camera cam9 has intrinsics but no entry in"
    ) as exc:
        load_rig(tmp_path)
    one_line_error(exc, tmp_path / "cam9.yaml")


def test_other_yaml_files_in_the_folder_are_ignored(tmp_path):
    save_rig(tmp_path, small_rig())
    write(tmp_path / "control_points.yaml", "points: {P1: [0, 0, 0]}\n")
    assert load_rig(tmp_path).names == ("cam2", "cam0", "cam1")


def test_missing_folder_or_extrinsics_file(tmp_path):
    with pytest.raises(CalibrationError, match="no such calibration folder"):
        load_rig(tmp_path / "absent")
    save_camera_info(tmp_path / "cam0.yaml", intrinsics("plumb_bob"))
    with pytest.raises(CalibrationError, match=r"extrinsics.yaml: missing") as exc:
        load_rig(tmp_path)
    one_line_error(exc, tmp_path / "extrinsics.yaml")


def test_bad_field_in_a_rig_names_the_camera_file(tmp_path):
    save_rig(tmp_path, small_rig())
    doc = yaml.safe_load((tmp_path / "cam1.yaml").read_text())
    doc["distortion_coefficients"]["data"] = doc["distortion_coefficients"]["data"][:3]
    write(tmp_path / "cam1.yaml", yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="expected 4 numbers, got 3") as exc:
        load_rig(tmp_path)
    one_line_error(exc, tmp_path / "cam1.yaml")
