"""The CSV layouts of CONTRACTS.md: round trips, and errors with the line number."""

from __future__ import annotations

import io

import numpy as np
import pytest

from uav_camera_array import csvio
from uav_camera_array.csvio import CsvError, ReadStats
from uav_camera_array.types import DetectionFrame, Detections, TrackEstimate, TrackSet


def frames():
    yield DetectionFrame("cam0", 0.0, Detections([[1.5, 2.25], [3.0, 4.0]], [5, 6], [100, 200]))
    yield DetectionFrame("cam1", 0.01, Detections.empty())
    yield DetectionFrame("cam0", 0.04, Detections([[7.125, 8.5]], [3], [50]))


def test_detections_round_trip_keeps_empty_frames(tmp_path):
    path = tmp_path / "d.csv"
    with csvio.DetectionWriter(path) as w:
        for f in frames():
            w.write(f)
    back = list(csvio.read_detections(path, cameras=["cam0", "cam1"]))
    want = list(frames())
    assert [(f.camera, f.stamp, len(f)) for f in back] == [
        (f.camera, f.stamp, len(f)) for f in want
    ]
    np.testing.assert_allclose(back[0].uv, want[0].uv, atol=1e-4)
    assert path.read_text().splitlines()[0] == "stamp,camera,u,v,area,intensity"


def test_optional_columns_default(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text("stamp,camera,u,v\n0.5,cam0,10,20\n")
    (frame,) = csvio.read_detections(path)
    assert frame.detections.area[0] == 1.0 and frame.detections.intensity[0] == 0.0


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("0.0,cam9,1,2,1,1\n", ":2: unknown camera 'cam9'"),
        ("zero,cam0,1,2,1,1\n", ":2: column stamp: 'zero' is not a number"),
        (
            "0.0,cam0,1,2,1,1\n0.0,cam1,1,2,1,1\n0.0,cam0,3,4,1,1\n",
            ":4: camera cam0: stamp 0.0 repeats",
        ),
        ("0.2,cam0,1,2,1,1\n0.1,cam0,1,2,1,1\n", ":3: camera cam0: stamp 0.1 goes back from 0.2"),
        ("0.0,cam0,inf,2,1,1\n", ":2: column u: 'inf' is not finite"),
    ],
)
def test_bad_detection_rows_name_the_line(tmp_path, body, needle):
    path = tmp_path / "d.csv"
    path.write_text("stamp,camera,u,v,area,intensity\n" + body)
    with pytest.raises(CsvError) as err:
        list(csvio.read_detections(path, cameras=["cam0", "cam1"]))
    assert str(err.value).startswith(str(path)) and needle in str(err.value)


def test_lenient_read_skips_and_counts_a_bad_row(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text(
        "stamp,camera,u,v,area,intensity\n0.0,cam0,1,2,1,1\n0.1,cam0,x,2,1,1\n0.2,cam0,3,4,1,1\n"
    )
    stats = ReadStats()
    got = list(csvio.read_detections(path, strict=False, stats=stats))
    assert [f.stamp for f in got] == [0.0, 0.2]
    assert stats.skipped == 1 and ":3:" in stats.warnings[0]


def test_missing_header_column(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text("stamp,camera,u\n0,cam0,1\n")
    with pytest.raises(CsvError, match=":1: header lacks column v"):
        list(csvio.read_detections(path))


def test_tracks_round_trip_with_sigma():
    cov = np.diag([0.04, 0.04, 0.04, 1, 1, 1])
    ts = TrackSet(
        1.5,
        (
            TrackEstimate(1.5, 3, [1, 2, 3], [0.5, 0, -1], cov),
            TrackEstimate(1.5, 4, [0, 0, 0], [0, 0, 0], cov, confirmed=False),
        ),
    )
    buf = io.StringIO()
    w = csvio.TrackWriter(buf)
    w.write(ts)
    w.close()
    assert w.rows == 1  # tentative tracks are not written by default
    path_text = buf.getvalue()
    assert path_text.splitlines()[0] == "stamp,track_id,x,y,z,vx,vy,vz,sigma"
    assert path_text.splitlines()[1].endswith(",0.2000")


def test_tracks_read_groups_by_stamp(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text(
        "stamp,track_id,x,y,z,vx,vy,vz,sigma\n0.1,1,0,0,0,0,0,0,0.1\n0.1,2,1,1,1,0,0,0,0.1\n0.2,1,0,0,1,0,0,10,0.2\n"
    )
    sets = list(csvio.read_tracks(path))
    assert [len(s) for s in sets] == [2, 1]
    assert sets[1].tracks[0].sigma == pytest.approx(0.2)


def test_truth_and_raw_layouts(tmp_path):
    path = tmp_path / "truth.csv"
    with csvio.TruthWriter(path) as w:
        w.write(0.0, 1, [1, 2, 3], [4, 5, 6])
    truth = csvio.read_truth(path)
    assert truth.dtype.names == ("stamp", "track_id", "x", "y", "z", "vx", "vy", "vz")
    raw_path = tmp_path / "raw.csv"
    with csvio.RawWriter(raw_path) as w:
        w.write(0.5, 0, [1, 2, 3], 0.3, 4)
    raw = csvio.read_raw(raw_path)
    assert raw["n_views"][0] == 4 and raw["reproj_rms"][0] == pytest.approx(0.3)
