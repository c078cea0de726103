"""``uav-camera-array replay``: what a user sees on good and bad input."""

from __future__ import annotations

import json

import pytest
from test_pipeline import write_flight

from uav_camera_array.cli import main


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    return write_flight(tmp_path_factory.mktemp("cmd_flight"), seconds=1.5)


def test_replay_prints_a_summary_and_where_the_outputs_are(flight, tmp_path, capsys):
    bag, calib = flight
    out = tmp_path / "out"
    assert main(["replay", str(bag), "--calib", str(calib), "-o", str(out), "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "replayed 1.4" in text and "real time" in text
    assert "accuracy against /ground_truth/tracks" in text
    for name in ("tracks.csv", "detections.csv", "report.json"):
        assert str(out / name) in text
        assert (out / name).is_file()
    assert (out / "bag" / "metadata.yaml").is_file()


def test_no_bag_option_writes_only_the_csvs_and_report(flight, tmp_path, capsys):
    bag, calib = flight
    assert (
        main(
            [
                "replay",
                str(bag),
                "--calib",
                str(calib),
                "-o",
                str(tmp_path),
                "--no-bag",
                "--no-plots",
            ]
        )
        == 0
    )
    assert not (tmp_path / "bag").exists()
    assert json.loads((tmp_path / "report.json").read_text())["status"] == "ok"


def test_truth_csv_option_is_used_for_the_evaluation(flight, tmp_path, capsys):
    import numpy as np
    from test_pipeline import T0, uav_at

    from uav_camera_array.csvio import TruthWriter

    bag, calib = flight
    truth = tmp_path / "truth.csv"
    t = np.arange(0, 1.5, 0.01)
    pos, vel = uav_at(t)
    with TruthWriter(truth) as w:
        for k in range(len(t)):
            w.write(T0 + t[k], 5, pos[k], vel[k])
    out = tmp_path / "out"
    assert (
        main(["replay", str(bag), "--calib", str(calib), "-o", str(out), "--truth", str(truth)])
        == 0
    )
    report = json.loads((out / "report.json").read_text())
    assert report["evaluation"]["truth"] == str(truth)


@pytest.mark.parametrize(
    "make_args, expected",
    [
        (
            lambda tmp, calib: [str(tmp / "missing_bag"), "--calib", str(calib)],
            "missing_bag: no such rosbag2",
        ),
        (lambda tmp, calib: [str(tmp / "bag"), "--calib", str(tmp / "nocalib")], "nocalib"),
        (
            lambda tmp, calib: [str(tmp / "bag"), "--calib", str(calib), "--workers", "0"],
            "--workers",
        ),
    ],
)
def test_bad_input_exits_2_with_one_line(flight, tmp_path, capsys, make_args, expected):
    bag, calib = flight
    (tmp_path / "bag").symlink_to(bag)
    code = main(["replay", *make_args(tmp_path, calib), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("uav-camera-array: ")
    assert expected in err


def test_damaged_bag_exits_2_naming_the_bag(tmp_path, capsys):
    bag, calib = write_flight(tmp_path, seconds=0.5)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:1000])
    code = main(["replay", str(bag), "--calib", str(calib), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and str(bag) in err


def test_replaying_again_into_the_same_folder_replaces_the_previous_outputs(
    flight, tmp_path, capsys
):
    bag, calib = flight
    args = ["replay", str(bag), "--calib", str(calib), "-o", str(tmp_path), "--no-plots"]
    assert main(args) == 0
    first = (tmp_path / "tracks.csv").read_text()
    assert main(args) == 0
    assert (tmp_path / "tracks.csv").read_text() == first
    assert (tmp_path / "bag" / "metadata.yaml").is_file()


def test_an_output_folder_holding_something_else_as_bag_is_not_deleted(flight, tmp_path, capsys):
    bag, calib = flight
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "precious.txt").write_text("mine")
    code = main(["replay", str(bag), "--calib", str(calib), "-o", str(tmp_path), "--force"])
    assert code == 2 and "not a previous replay's output bag" in capsys.readouterr().err
    assert (tmp_path / "bag" / "precious.txt").read_text() == "mine"


def test_the_configured_camera_subset_is_what_is_replayed(flight, tmp_path, capsys):
    from uav_camera_array.calibration.io import load_rig

    bag, calib = flight
    names = load_rig(calib).names
    subset = tmp_path / "subset.yaml"
    subset.write_text(f"/**:\n  ros__parameters:\n    cameras: [{names[0]}, {names[-1]}]\n")
    out = tmp_path / "out"
    argv = ["replay", str(bag), "--calib", str(calib), "-o", str(out), "--no-bag", "--no-plots"]
    assert main([*argv, "--config", str(subset)]) == 0
    assert json.loads((out / "report.json").read_text())["cameras"] == [names[0], names[-1]]
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text(f"/**:\n  ros__parameters:\n    cameras: [{names[0]}, nosuch]\n")
    assert main([*argv, "--config", str(unknown)]) == 2
    assert "cameras: 'nosuch' is not in the calibration" in capsys.readouterr().err


def test_an_evaluation_without_a_match_prints_n_a_not_nan(flight, tmp_path, capsys):
    import numpy as np
    from test_pipeline import T0, uav_at

    from uav_camera_array.csvio import TruthWriter

    bag, calib = flight
    truth = tmp_path / "far_truth.csv"
    t = np.arange(0, 1.5, 0.05)
    pos, vel = uav_at(t)
    with TruthWriter(truth) as w:
        for k in range(len(t)):
            w.write(T0 + t[k], 1, pos[k] + [100.0, 0.0, 0.0], vel[k])  # beyond every gate
    out = tmp_path / "out"
    argv = ["replay", str(bag), "--calib", str(calib), "-o", str(out), "--truth", str(truth)]
    assert main([*argv, "--no-bag", "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "matched 0 of 30" in text
    assert "RMSE x n/a, y n/a, z n/a, 3D n/a; MOTP n/a" in text and "nan" not in text


def test_a_calibration_that_fits_no_stream_exits_2_after_recording_why(tmp_path, capsys, caplog):
    from test_pipeline import rig_of

    from uav_camera_array.calibration.io import Rig, save_rig
    from uav_camera_array.camera import Camera, Intrinsics

    rig = rig_of()
    bag, _ = write_flight(tmp_path, seconds=0.25)
    big = Rig([Camera(c.name, Intrinsics.create(2048, 2048, 1700.0, name=c.name), c.pose)
               for c in rig.cameras])  # fmt: skip
    save_rig(tmp_path / "big_calib", big)
    out = tmp_path / "out"
    code = main(["replay", str(bag), "--calib", str(tmp_path / "big_calib"), "-o", str(out)])
    captured = capsys.readouterr()
    errors = [ln for ln in captured.err.splitlines() if ln.startswith("uav-camera-array: ")]
    assert code == 2 and len(errors) == 1
    assert (
        "no usable frames" in errors[0]
        and "cam0: 320x240 delivered, 2048x2048 calibrated" in errors[0]
    )
    assert "replayed" not in captured.out
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "failed" and "no usable frames" in report["error"]
    assert (out / "bag" / "metadata.yaml").is_file()
    # The per-camera size warnings are in the report, not logged before the one line
    # that already says it all.
    assert any("such frames are skipped" in w for w in report["warnings"])
    assert not any("such frames are skipped" in r.getMessage() for r in caplog.records)


def test_the_summary_lists_the_cameras_that_had_a_stream(flight, tmp_path, capsys):
    from test_pipeline import rig_with_an_unstreamed_camera

    bag, _ = flight
    calib = rig_with_an_unstreamed_camera(tmp_path / "calib4")
    argv = ["replay", str(bag), "--calib", str(calib), "-o", str(tmp_path / "out"), "--no-bag"]
    assert main([*argv, "--no-plots"]) == 0
    assert "s of cam0, cam1, cam2 in " in capsys.readouterr().out


def _listing(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.parametrize("inside", ["", "out"])
def test_the_input_bags_own_folder_is_refused_even_with_force(tmp_path, capsys, inside):
    # `simulate` writes calib/ and truth.csv into the bag folder; `-o` pointing there
    # (or below) wrote the replay's outputs into the recording itself.
    bag, _ = write_flight(tmp_path, seconds=0.25)
    before = _listing(bag)
    out = bag / inside if inside else bag
    code = main(["replay", str(bag), "--calib", str(bag.parent / "calib"), "-o", str(out),
                 "--force"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith(f"uav-camera-array: {out}: ") and "input bag" in err
    assert _listing(bag) == before


def test_a_non_empty_folder_that_is_not_an_earlier_output_needs_force(flight, tmp_path, capsys):
    bag, calib = flight
    (tmp_path / "notes.txt").write_text("mine")
    argv = ["replay", str(bag), "--calib", str(calib), "-o", str(tmp_path), "--no-plots"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(tmp_path) in err and "--force" in err
    assert _listing(tmp_path) == ["notes.txt"]
    assert main([*argv, "--force"]) == 0
    assert (tmp_path / "notes.txt").read_text() == "mine"
    assert (tmp_path / "tracks.csv").is_file()


def test_a_rerun_removes_the_earlier_outputs_it_does_not_write_again(flight, tmp_path, capsys):
    bag, calib = flight
    argv = ["replay", str(bag), "--calib", str(calib), "-o", str(tmp_path)]
    assert main(argv) == 0
    assert (tmp_path / "bag").is_dir() and (tmp_path / "top_view.png").is_file()
    (tmp_path / "plots").mkdir()  # e.g. `evaluate ... -o OUT/plots`: not the replay's
    (tmp_path / "plots" / "top_view.png").write_bytes(b"not ours")
    (tmp_path / "notes.txt").write_text("mine")
    # An earlier output of ours: no --force needed.
    assert main([*argv, "--no-bag", "--no-plots"]) == 0
    assert _listing(tmp_path) == [
        "detections.csv",
        "notes.txt",
        "plots",
        "plots/top_view.png",
        "report.json",
        "tracks.csv",
    ]


def test_an_input_lying_where_the_replay_writes_is_refused(flight, tmp_path, capsys):
    bag, calib = flight
    out = tmp_path / "out"
    argv = ["--calib", str(calib), "-o", str(out), "--no-plots"]
    assert main(["replay", str(bag), *argv]) == 0
    before = _listing(out / "bag")
    # Replaying the output bag into its own folder would first remove it.
    assert main(["replay", str(out / "bag"), *argv, "--force"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"uav-camera-array: {out}: ") and str(out / "bag") in err
    assert _listing(out / "bag") == before


def test_a_misspelt_parameter_in_a_node_section_is_refused_naming_the_file(
    flight, tmp_path, capsys
):
    # CONTRACTS: bad input is a one-line refusal. A typo in the tracker's own section
    # used to be a warning with the default value quietly used (exit 0).
    bag, calib = flight
    argv = ["replay", str(bag), "--calib", str(calib), "--no-bag", "--no-plots"]
    typo = tmp_path / "typo.yaml"
    typo.write_text("tracker:\n  ros__parameters:\n    max_sped: 30.0\n")
    assert main([*argv, "-o", str(tmp_path / "a"), "--config", str(typo)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"uav-camera-array: {typo}: tracker:")
    assert "max_sped" in err[0]
    # A bad value names the file that set it, of several given.
    good = tmp_path / "good.yaml"
    good.write_text("tracker:\n  ros__parameters:\n    max_coast_time: 1.0\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("tracker:\n  ros__parameters:\n    max_speed: fast\n")
    assert (
        main([*argv, "-o", str(tmp_path / "b"), "--config", str(bad), "--config", str(good)]) == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{bad}: tracker: max_speed: expected a number" in err[0]
    # Names under /** that no replayed node declares are other nodes' (capture's): kept.
    shared = tmp_path / "shared.yaml"
    shared.write_text("/**:\n  ros__parameters:\n    sources: [sim]\n")
    assert main([*argv, "-o", str(tmp_path / "c"), "--config", str(shared)]) == 0


def test_an_output_path_that_is_a_file_is_refused_saying_so(flight, tmp_path, capsys):
    bag, calib = flight
    out = tmp_path / "tracks.csv"
    out.write_text("stamp,track_id\n")
    assert main(["replay", str(bag), "--calib", str(calib), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{out}: is a file, not a folder" in err[0]
    assert out.read_text() == "stamp,track_id\n"


def test_a_calibration_not_in_map_warns_that_the_accuracy_means_nothing(flight, tmp_path):
    import shutil

    bag, calib = flight
    local = tmp_path / "calib"
    shutil.copytree(calib, local)
    ext = local / "extrinsics.yaml"
    ext.write_text(ext.read_text().replace("frame_id: map", "frame_id: selfcal_cam0"))
    out = tmp_path / "out"
    assert (
        main(["replay", str(bag), "--calib", str(local), "-o", str(out), "--no-bag", "--no-plots"])
        == 0
    )
    warnings = json.loads((out / "report.json").read_text())["warnings"]
    assert any("'selfcal_cam0', not 'map'" in w for w in warnings), warnings
    assert (
        main(
            [
                "replay",
                str(bag),
                "--calib",
                str(calib),
                "-o",
                str(tmp_path / "o2"),
                "--no-bag",
                "--no-plots",
            ]
        )
        == 0
    )
    warnings = json.loads((tmp_path / "o2" / "report.json").read_text())["warnings"]
    assert not any("not 'map'" in w for w in warnings)
