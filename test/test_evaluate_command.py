"""``uav-camera-array evaluate``: tracks against truth from a CSV or a bag."""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.cli import main
from uav_camera_array.csvio import TrackWriter, TruthWriter
from uav_camera_array.types import TrackEstimate, TrackSet


@pytest.fixture
def files(tmp_path):
    """Two UAVs for 5 s at 20 Hz; the tracks are 5 cm off in z, with their own ids."""
    truth = tmp_path / "truth.csv"
    tracks = tmp_path / "tracks.csv"
    with TruthWriter(truth) as tw, TrackWriter(tracks) as trw:
        for k in range(100):
            t = k * 0.05
            sets = []
            for uid, y in ((1, 0.0), (2, 8.0)):
                p = np.array([3.0 * t, y, 20.0])
                tw.write(t, uid, p, (3.0, 0.0, 0.0))
                sets.append(
                    TrackEstimate(t, uid + 10, p + [0, 0, 0.05], [3.0, 0, 0], np.eye(6) * 1e-4)
                )
            trw.write(TrackSet(t, tuple(sets)))
    return tracks, truth


def test_prints_rmse_mota_switches_and_writes_plots(files, tmp_path, capsys):
    tracks, truth = files
    code = main(["evaluate", str(tracks), "--truth", str(truth), "-o", str(tmp_path / "plots")])
    out = capsys.readouterr().out
    assert code == 0
    assert "RMSE x 0.0000 m, y 0.0000 m, z 0.0500 m" in out
    assert "MOTA 1.0000" in out and "identity switches 0" in out and "false tracks 0" in out
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "altitude.png",
        "error.png",
        "top_view.png",
    ]


def test_truth_can_come_from_a_bag(files, tmp_path, capsys):
    from uav_camera_array import messages
    from uav_camera_array.bagio import BagWriter
    from uav_camera_array.csvio import read_truth

    tracks, truth_csv = files
    truth = read_truth(truth_csv)
    types = messages.rosbags_types()
    bag = tmp_path / "truth_bag"
    with BagWriter(bag) as w:
        w.add_topic("/ground_truth/tracks", "sensor_msgs/msg/PointCloud2")
        for t in np.unique(truth["stamp"]):
            rows = truth[truth["stamp"] == t]
            ts = TrackSet(
                float(t),
                tuple(
                    TrackEstimate(
                        float(t),
                        int(r["track_id"]),
                        (r["x"], r["y"], r["z"]),
                        (r["vx"], r["vy"], r["vz"]),
                        np.eye(6) * 1e-6,
                    )
                    for r in rows
                ),
            )
            w.write("/ground_truth/tracks", messages.tracks_to_msg(ts, types), float(t))
    code = main(["evaluate", str(tracks), "--truth", str(bag)])
    out = capsys.readouterr().out
    assert code == 0 and "MOTA 1.0000" in out and "z 0.0500 m" in out


def test_unreadable_truth_is_a_one_line_error(files, tmp_path, capsys):
    tracks, _ = files
    bad = tmp_path / "bad.csv"
    bad.write_text("stamp,track_id,x,y,z\n0.0,1,abc,0,0\n")
    code = main(["evaluate", str(tracks), "--truth", str(bad)])
    err = capsys.readouterr().err
    assert (
        code == 2 and "bad.csv:2: column x: 'abc' is not a number" in err and err.count("\n") == 1
    )


def test_a_missing_truth_csv_is_named_as_a_csv(tmp_path, capsys):
    from uav_camera_array import cli

    tracks = tmp_path / "t.csv"
    tracks.write_text("stamp,track_id,x,y,z,vx,vy,vz,sigma\n0.0,1,0,0,0,0,0,0,0.1\n")
    assert cli.main(["evaluate", str(tracks), "--truth", str(tmp_path / "nosuch.csv")]) == 2
    err = capsys.readouterr().err
    assert "nosuch.csv: cannot read" in err and "bag" not in err
