"""CLEAR-MOT scores, per-axis RMSE, the triangulation bound and the plots."""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.evaluation import (
    EvaluationError,
    evaluate,
    plot,
    track_rows,
    triangulation_crlb,
)
from uav_camera_array.sim.detection_level import ring_rig
from uav_camera_array.types import TrackEstimate, TrackSet

TRUTH = [("stamp", float), ("track_id", np.int64), ("x", float), ("y", float), ("z", float)]
TRACK = [
    (n, np.int64 if n == "track_id" else float)
    for n in ("stamp", "track_id", "x", "y", "z", "vx", "vy", "vz", "sigma")
]


def _truth(n_steps: int = 100, dt: float = 0.1) -> np.ndarray:
    """Two UAVs flying parallel 10 m apart along x at 2 m/s."""
    rows = []
    for k in range(n_steps):
        t = k * dt
        rows.append((t, 1, 2.0 * t, 0.0, 20.0))
        rows.append((t, 2, 2.0 * t, 10.0, 20.0))
    return np.array(rows, dtype=TRUTH)


def _tracks_from(truth: np.ndarray, ids: dict[int, int], offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    out = np.zeros(truth.shape[0], dtype=TRACK)
    for n in ("stamp", "x", "y", "z"):
        out[n] = truth[n]
    out["track_id"] = [ids[int(i)] for i in truth["track_id"]]
    out["vx"] = 2.0
    for k, ax in enumerate("xyz"):
        out[ax] += offset[k]
    return out


def test_perfect_tracks_with_other_ids_score_mota_one():
    truth = _truth()
    res = evaluate(_tracks_from(truth, {1: 17, 2: 42}), truth)
    assert res.mota == 1.0
    assert res.id_switches == 0 and res.false_tracks == 0
    assert res.rmse_3d == pytest.approx(0.0, abs=1e-12)
    assert res.matches == truth.shape[0]


def test_a_constant_offset_shows_in_its_axis_only():
    truth = _truth()
    res = evaluate(_tracks_from(truth, {1: 1, 2: 2}, offset=(0.1, 0.0, -0.05)), truth)
    np.testing.assert_allclose(res.rmse, [0.1, 0.0, 0.05], atol=1e-12)


def test_swapping_identities_mid_flight_counts_two_switches_while_far_apart():
    truth = _truth()
    tracks = _tracks_from(truth, {1: 1, 2: 2})
    late = tracks["stamp"] >= 5.0
    tracks["track_id"][late] = 3 - tracks["track_id"][late]  # the two ids trade UAVs
    res = evaluate(tracks, truth)
    assert res.id_switches == 2
    assert res.id_switches_separated == 2  # the UAVs were 10 m apart: no excuse
    assert res.mota == pytest.approx(1.0 - 2 / truth.shape[0])


def test_a_switch_between_close_uavs_is_not_counted_as_separated():
    truth = _truth()
    truth["y"][truth["track_id"] == 2] = 1.5  # flying 1.5 m apart
    tracks = _tracks_from(truth, {1: 1, 2: 2})
    late = tracks["stamp"] >= 5.0
    tracks["track_id"][late] = 3 - tracks["track_id"][late]
    res = evaluate(tracks, truth, separation=2.0)
    assert res.id_switches == 2 and res.id_switches_separated == 0


def test_misses_false_positives_and_false_tracks_are_counted():
    truth = _truth()
    tracks = _tracks_from(truth, {1: 1, 2: 2})
    tracks = tracks[~((tracks["track_id"] == 2) & (tracks["stamp"] < 3.0))]  # UAV 2 found late
    ghost = np.zeros(20, dtype=TRACK)
    ghost["stamp"] = np.arange(20) * 0.1
    ghost["track_id"] = 99
    ghost["x"], ghost["y"], ghost["z"] = 50.0, 50.0, 5.0
    res = evaluate(np.concatenate([tracks, ghost]), truth)
    assert res.misses == 30
    assert res.false_positives == 20
    assert res.false_tracks == 1
    assert res.mota == pytest.approx(1.0 - 50 / truth.shape[0])


def test_tracks_are_moved_to_the_truth_stamps_along_their_velocity():
    truth = _truth()
    tracks = _tracks_from(truth, {1: 1, 2: 2})
    tracks["stamp"] += 0.03  # reported 30 ms later, positions advanced accordingly
    tracks["x"] += 2.0 * 0.03
    res = evaluate(tracks, truth, max_dt=0.05)
    assert res.rmse_3d == pytest.approx(0.0, abs=1e-9)


def test_tracksets_are_accepted_as_well_as_rows():
    ts = [TrackSet(0.0, (TrackEstimate(0.0, 3, [0, 0, 20], [2, 0, 0], np.eye(6) * 1e-4),))]
    rows = track_rows(ts)
    assert rows["track_id"].tolist() == [3] and rows["sigma"][0] == pytest.approx(0.01)


def test_truth_without_positions_is_refused():
    bad = np.zeros(3, dtype=[("stamp", float), ("track_id", np.int64)])
    with pytest.raises(EvaluationError, match="truth: missing field x"):
        evaluate(np.zeros(0, dtype=TRACK), bad)


def test_crlb_scales_with_the_pixel_noise_squared_and_falls_with_more_cameras():
    X = np.array([[0.0, 0.0, 25.0], [5.0, -3.0, 30.0]])
    c2 = triangulation_crlb(ring_rig(2), X, 0.5)
    c2b = triangulation_crlb(ring_rig(2), X, 1.0)
    np.testing.assert_allclose(c2b, 4.0 * c2, rtol=1e-12)
    c4 = triangulation_crlb(ring_rig(4), X, 0.5)
    assert np.all(np.trace(c4, axis1=1, axis2=2) < np.trace(c2, axis1=1, axis2=2))


def test_plots_are_written_as_png(tmp_path):
    truth = _truth()
    res = evaluate(_tracks_from(truth, {1: 1, 2: 2}, offset=(0.02, 0, 0)), truth)
    paths = plot(res, tmp_path / "plots")
    assert [p.name for p in paths] == ["top_view.png", "altitude.png", "error.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_summary_and_dict_carry_the_scores():
    truth = _truth()
    res = evaluate(_tracks_from(truth, {1: 1, 2: 2}), truth)
    d = res.to_dict()
    assert d["mota"] == 1.0 and d["id_switches"] == 0 and d["tracks"] == 2
    text = res.summary()
    assert "MOTA 1.0000" in text and "RMSE x" in text and "false tracks 0" in text
