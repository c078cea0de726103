"""The 3D tracker: each component alone, then the loop, then the stage."""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.calibration.io import Rig
from uav_camera_array.sim.detection_level import ring_rig
from uav_camera_array.tracking import (
    ConstantVelocityPredictor,
    GNNAssociator,
    KalmanUpdater,
    MotionValidator,
    Tracker,
    TrackerStage,
    TrackingError,
    TrackingParams,
)
from uav_camera_array.types import Observations

SIGMA = 0.02  # m per axis, measurement noise of the synthetic points below


def _cov(n: int, sigma: float = SIGMA) -> np.ndarray:
    return np.tile(np.eye(3) * sigma**2, (n, 1, 1))


def _run(tracker: Tracker, stamps, points_per_step):
    out = []
    for t, pts in zip(stamps, points_per_step):
        pts = np.asarray(pts, float).reshape(-1, 3)
        out.append(tracker.step(float(t), pts, _cov(len(pts))))
    return out


# --------------------------------------------------------------------------- components


def test_predictor_moves_state_at_constant_velocity():
    pred = ConstantVelocityPredictor(max_acceleration=10.0)
    x = np.array([[1.0, 2.0, 3.0, 4.0, -5.0, 0.5]])
    xp, _ = pred.predict(x, np.zeros((1, 6, 6)), np.array([0.5]))
    np.testing.assert_allclose(xp[0], [3.0, -0.5, 3.25, 4.0, -5.0, 0.5])


def test_process_noise_is_white_acceleration_with_sigma_half_the_maximum():
    pred = ConstantVelocityPredictor(max_acceleration=10.0)
    dt = 0.1
    _, P = pred.predict(np.zeros((1, 6)), np.zeros((1, 6, 6)), np.array([dt]))
    q = 5.0**2
    assert P[0, 0, 0] == pytest.approx(q * dt**4 / 4)
    assert P[0, 0, 3] == pytest.approx(q * dt**3 / 2)
    assert P[0, 3, 3] == pytest.approx(q * dt**2)


def test_update_matches_the_scalar_kalman_gain_per_axis():
    upd = KalmanUpdater()
    P = np.diag([4.0, 4.0, 4.0, 1.0, 1.0, 1.0])[None]
    R = np.eye(3)[None] * 1.0
    x, Pn = upd.update(np.zeros((1, 6)), P, np.array([[1.0, 2.0, 3.0]]), R)
    # K = 4 / (4 + 1) on each position axis, velocity uncorrelated so untouched.
    np.testing.assert_allclose(x[0], [0.8, 1.6, 2.4, 0, 0, 0])
    np.testing.assert_allclose(np.diag(Pn[0]), [0.8, 0.8, 0.8, 1.0, 1.0, 1.0])


def test_gate_leaves_far_points_unassigned():
    assoc = GNNAssociator("euclidean", gate=1.0)
    x = np.zeros((1, 6))
    ti, pi, _ = assoc.associate(x, np.zeros((1, 6, 6)), np.array([[3.0, 0, 0]]), _cov(1))
    assert ti.size == 0 and pi.size == 0


def test_hungarian_finds_the_global_assignment_not_the_greedy_one():
    # Greedy would give track 0 the point at 0.9 and leave track 1 outside its gate.
    assoc = GNNAssociator("euclidean", gate=1.5)
    x = np.zeros((2, 6))
    x[1, 0] = 2.0
    z = np.array([[0.9, 0, 0], [-0.5, 0, 0]])
    ti, pi, _ = assoc.associate(x, np.zeros((2, 6, 6)), z, _cov(2))
    assert dict(zip(ti.tolist(), pi.tolist())) == {0: 1, 1: 0}


def test_confirmed_tracks_choose_before_tentative_ones():
    assoc = GNNAssociator("euclidean", gate=1.0)
    x = np.zeros((2, 6))
    x[1, 0] = 0.05  # the tentative track is even closer to the only point
    ti, pi, _ = assoc.associate(
        x, np.zeros((2, 6, 6)), np.array([[0.1, 0, 0]]), _cov(1), np.array([0, 1])
    )
    assert ti.tolist() == [0]


def test_unambiguous_pairs_skip_the_hungarian_solver_with_its_answer():
    """Where no gated row or column has two candidates the pairs are taken directly:
    the same pairs in the same order as linear_sum_assignment gives."""
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(3)
    assoc = GNNAssociator("mahalanobis", gate=16.27)
    paths = {True: 0, False: 0}
    for _ in range(200):
        k, m = rng.integers(0, 7, 2)
        x = np.zeros((k, 6))
        x[:, :3] = rng.uniform(-1.5, 1.5, (k, 3))
        P = np.tile(np.eye(6) * 0.01, (k, 1, 1))
        z = rng.uniform(-1.5, 1.5, (m, 3))
        z[: min(k, m) // 2] = x[: min(k, m) // 2, :3] + rng.normal(0.0, 0.05, (min(k, m) // 2, 3))
        R = _cov(m, 0.1)
        tier = rng.integers(0, 2, k)
        ti, pi, cost = assoc.associate(x, P, z, R, tier)
        # Reference: every tier through the Hungarian solver.
        full = assoc.cost(x, P, z, R) if k and m else np.zeros((k, m))
        free = np.ones(m, bool)
        ref_t, ref_p = [], []
        for level in sorted(set(tier.tolist())):
            rows, cols = np.flatnonzero(tier == level), np.flatnonzero(free)
            sub = full[np.ix_(rows, cols)]
            ok = sub <= assoc.gate
            if not cols.size or not ok.any():
                continue
            paths[bool(ok.sum(axis=0).max() == 1 and ok.sum(axis=1).max() == 1)] += 1
            r, c = linear_sum_assignment(np.where(ok, sub, assoc.gate * 1e3 + 1.0))
            keep = ok[r, c]
            ref_t += rows[r[keep]].tolist()
            ref_p += cols[c[keep]].tolist()
            free[cols[c[keep]]] = False
        assert ti.tolist() == ref_t and pi.tolist() == ref_p
        np.testing.assert_array_equal(cost, full[ti, pi])
    assert min(paths.values()) > 10  # both paths taken


def test_motion_validator_accepts_a_straight_flight_and_rejects_jumps():
    v = MotionValidator(max_speed=30.0, max_acceleration=10.0, max_turn_deg=60.0)
    t = np.arange(5) / 30.0
    straight = np.column_stack([10.0 * t, np.zeros(5), np.full(5, 20.0)])
    sigma = np.full(5, SIGMA)
    assert v.reason(t, straight, sigma) is None
    too_fast = straight * 10.0
    assert "speed" in v.reason(t, too_fast, sigma)
    zigzag = straight.copy()
    zigzag[1::2, 1] += 1.0  # 1 m side steps at 30 Hz: thousands of m/s^2
    assert v.reason(t, zigzag, sigma) is not None


# --------------------------------------------------------------------------- the loop


def test_one_uav_is_confirmed_after_m_hits_and_tracked_below_the_measurement_noise():
    rng = np.random.default_rng(3)
    p = TrackingParams(confirm_hits=3, confirm_window=5)
    tr = Tracker(p)
    t = np.arange(200) / 30.0
    truth = np.column_stack([8.0 * t, 2.0 * t, 20.0 + 0.1 * t])
    out = _run(tr, t, truth + rng.normal(0, SIGMA, truth.shape))
    assert len(out[1].tracks) == 0 and len(out[2].tracks) == 1  # third hit confirms
    est = np.array([ts.tracks[0].position for ts in out[50:]])
    rmse = np.sqrt(np.mean(np.sum((est - truth[50:]) ** 2, axis=1)))
    assert rmse < np.sqrt(3) * SIGMA
    vel = out[-1].tracks[0].velocity
    sig_v = np.sqrt(np.diag(out[-1].tracks[0].covariance)[3:])
    assert np.all(np.abs(vel - [8.0, 2.0, 0.1]) < 4 * sig_v + 0.05)
    assert {ts.tracks[0].track_id for ts in out[2:]} == {out[2].tracks[0].track_id}


def test_identity_survives_a_short_gap_and_the_track_dies_after_k_misses():
    p = TrackingParams(max_misses=10, max_coast_time=10.0)
    tr = Tracker(p)
    t = np.arange(100) / 30.0
    truth = np.column_stack([5.0 * t, np.zeros_like(t), np.full_like(t, 20.0)])
    steps = [truth[k] if not (30 <= k < 36) else [] for k in range(60)] + [[] for _ in range(40)]
    out = _run(tr, t, steps)
    ids = {trk.track_id for ts in out[:60] for trk in ts.tracks}
    assert len(ids) == 1
    assert all(len(ts.tracks) == 1 for ts in out[2:69])  # coasts through 9 misses
    assert all(len(ts.tracks) == 0 for ts in out[69:])  # and dies at the 10th


def test_two_crossing_uavs_keep_their_identities():
    rng = np.random.default_rng(4)
    tr = Tracker(TrackingParams())
    t = np.arange(300) / 30.0
    # Perpendicular straight paths crossing at t = 5 s with 3 m vertical separation.
    a = np.column_stack([10.0 * (t - 5), np.zeros_like(t), np.full_like(t, 20.0)])
    b = np.column_stack([np.zeros_like(t), 10.0 * (t - 5), np.full_like(t, 23.0)])
    pts = [np.stack([a[k], b[k]]) + rng.normal(0, SIGMA, (2, 3)) for k in range(t.size)]
    out = _run(tr, t, pts)
    first = {round(trk.position[2]): trk.track_id for trk in out[10].tracks}
    last = {round(trk.position[2]): trk.track_id for trk in out[-1].tracks}
    assert first == last and len(first) == 2


def test_clutter_points_do_not_become_confirmed_tracks():
    rng = np.random.default_rng(5)
    tr = Tracker(TrackingParams())
    t = np.arange(300) / 30.0
    out = _run(tr, t, [rng.uniform(-50, 50, (5, 3)) for _ in t])
    assert sum(len(ts.tracks) for ts in out) == 0


def test_a_target_faster_than_the_speed_limit_is_never_confirmed():
    tr = Tracker(TrackingParams(max_speed=20.0))
    t = np.arange(60) / 30.0
    fast = np.column_stack([80.0 * t, np.zeros_like(t), np.full_like(t, 20.0)])
    out = _run(tr, t, fast)
    assert sum(len(ts.tracks) for ts in out) == 0


def test_time_going_back_is_an_error():
    tr = Tracker()
    tr.step(1.0, np.zeros((0, 3)), np.zeros((0, 3, 3)))
    with pytest.raises(TrackingError, match="goes back"):
        tr.step(0.5, np.zeros((0, 3)), np.zeros((0, 3, 3)))


def test_m_greater_than_n_is_refused():
    with pytest.raises(TrackingError, match="confirm_hits"):
        Tracker(TrackingParams(confirm_hits=6, confirm_window=5))


# --------------------------------------------------------------------------- stage


def test_stage_triangulates_groups_and_tracks_them():
    cams = ring_rig(3)
    stage = TrackerStage(Rig(cams), {"triangulation": {"sigma_px": 0.3}})
    rng = np.random.default_rng(6)
    for k in range(10):
        X = np.array([[1.0 + 0.3 * k, 2.0, 25.0], [-5.0, 4.0, 30.0]])
        uv = np.concatenate([c.project(X) for c in cams]) + rng.normal(0, 0.3, (6, 2))
        obs = Observations(k / 30.0, np.tile([0, 1], 3), np.repeat([0, 1, 2], 2), uv)
        tracks = stage.push(obs)
    assert len(tracks.tracks) == 2
    assert stage.last_triangulation.valid.all()
    assert stage.mean_rms < 3 * 0.3
    got = sorted(tuple(np.round(t.position)) for t in tracks.tracks)
    assert got == [(-5.0, 4.0, 30.0), (4.0, 2.0, 25.0)]


def test_stage_numbers_the_points_by_sorted_group_id_whatever_the_ids():
    """Contiguous ids 0..n-1 skip np.unique; gapped ones go through it, same order."""
    cams = ring_rig(3)
    stage = TrackerStage(Rig(cams), {"triangulation": {"sigma_px": 0.3}})
    X = np.array([[1.0, 2.0, 25.0], [-5.0, 4.0, 30.0], [3.0, -6.0, 20.0]])
    uv = np.concatenate([c.project(X) for c in cams])
    cam = np.repeat([0, 1, 2], 3)
    contiguous = stage.triangulate(Observations(0.0, np.tile([2, 0, 1], 3), cam, uv))
    np.testing.assert_array_equal(stage.last_groups, [0, 1, 2])
    gapped = stage.triangulate(Observations(0.0, np.tile([9, 4, 7], 3), cam, uv))
    np.testing.assert_array_equal(stage.last_groups, [4, 7, 9])
    np.testing.assert_array_equal(contiguous.points, gapped.points)
    np.testing.assert_allclose(contiguous.points, X[[1, 2, 0]], atol=1e-6)


def test_stage_reads_its_parameters_from_a_mapping_and_rejects_unknown_ones():
    from uav_camera_array.config import ConfigError

    stage = TrackerStage(Rig(ring_rig(2)), {"max_speed": 12.0, "selection": {"policy": "longest"}})
    assert stage.params.max_speed == 12.0
    with pytest.raises(ConfigError, match="max_sped"):
        TrackerStage(Rig(ring_rig(2)), {"max_sped": 12.0})


def test_the_shipped_parameter_file_builds_the_stage(repo_root):
    from uav_camera_array.config import load_parameter_files
    from uav_camera_array.tracking import TrackerStageParams

    params = load_parameter_files([repo_root / "config" / "tracker.yaml"])["tracker"]
    assert TrackerStage(Rig(ring_rig(2)), params).params == TrackerStageParams()


def test_ray_triangulation_agrees_with_levenberg_marquardt_within_the_noise():
    from uav_camera_array.triangulation import triangulate, triangulate_rays

    cams = ring_rig(4)
    rng = np.random.default_rng(8)
    X = rng.normal([0, 0, 25], 8.0, (50, 3))
    point = np.repeat(np.arange(50), 4)
    camera = np.tile(np.arange(4), 50)
    uv = np.concatenate([cams[c].project(X[p][None]) for p, c in zip(point, camera)]) + rng.normal(
        0, 0.5, (200, 2)
    )
    lm = triangulate(cams, point, camera, uv, 50, 0.5)
    rays = triangulate_rays(cams, point, camera, uv, 50, 0.5)
    assert rays.valid.all() and lm.valid.all()
    sigma = np.sqrt(np.trace(lm.covariance, axis1=1, axis2=2))
    # Both estimate the same point; they differ by a small fraction of its uncertainty.
    assert np.all(np.linalg.norm(rays.points - lm.points, axis=1) < 0.3 * sigma)
    np.testing.assert_allclose(np.trace(rays.covariance, axis1=1, axis2=2), sigma**2, rtol=0.25)


def test_a_light_standing_on_the_ground_is_dropped_and_not_tracked_again():
    rng = np.random.default_rng(9)
    p = TrackingParams(static_speed=0.3, static_time=1.0, static_max_z=2.0)
    tr = Tracker(p)
    t = np.arange(150) / 20.0
    lamp = np.array([-15.0, 0.0, 0.3])
    out = _run(tr, t, [lamp + rng.normal(0, SIGMA, 3) for _ in t])
    # Held on probation near the ground, recognised once a second of hits fits no motion.
    assert all(not ts.tracks for ts in out)
    assert len(tr.clutter.points) == 1 and np.linalg.norm(tr.clutter.points[0] - lamp) < 4 * SIGMA
    assert not tr.tracks  # and not born again there


def test_a_uav_taking_off_from_the_ground_is_confirmed_once_it_moves():
    p = TrackingParams(static_speed=0.3, static_time=1.0, static_max_z=2.0)
    tr = Tracker(p)
    t = np.arange(90) / 30.0
    z = np.where(t < 0.4, 0.0, 2.0 * (t - 0.4))  # sits 0.4 s, then climbs at 2 m/s
    out = _run(tr, t, [np.array([5.0, 5.0, zk]) for zk in z])
    first = next(k for k, ts in enumerate(out) if ts.tracks)
    assert t[first] <= 1.2  # a second of record, or above 2 m, whichever first
    assert all(len(ts.tracks) == 1 for ts in out[first:])


def test_a_uav_flying_slowly_overhead_is_not_taken_for_a_ground_light():
    p = TrackingParams(static_speed=0.3, static_time=1.0, static_max_z=2.0)
    tr = Tracker(p)
    t = np.arange(150) / 20.0
    hover = np.array([0.0, 0.0, 20.0])
    out = _run(tr, t, [hover + [0.01 * k, 0, 0] for k in range(t.size)])
    assert all(len(ts.tracks) == 1 for ts in out[2:])


def test_the_euclidean_metric_of_eq_11_tracks_as_well():
    rng = np.random.default_rng(10)
    tr = Tracker(TrackingParams(metric="euclidean", gate_euclidean=0.5))
    t = np.arange(100) / 30.0
    truth = np.column_stack([6.0 * t, np.zeros_like(t), np.full_like(t, 20.0)])
    out = _run(tr, t, truth + rng.normal(0, SIGMA, truth.shape))
    assert {trk.track_id for ts in out[2:] for trk in ts.tracks} == {1}
    assert np.linalg.norm(out[-1].tracks[0].position - truth[-1]) < 4 * SIGMA


def test_of_two_tracks_that_end_up_on_one_spot_the_younger_goes():
    tr = Tracker(TrackingParams(birth_exclusion=0.5))
    t = np.arange(150) / 30.0
    a = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, 20.0)])
    # A second stream drifts onto the first at 1 m/s and stays 0.3 m from it.
    b = a + np.column_stack([np.maximum(3.0 - np.maximum(t - 0.3, 0.0), 0.3), 0 * t, 0 * t])
    pts = [a[k][None] if k < 5 else np.stack([a[k], b[k]]) for k in range(t.size)]
    out = _run(tr, t, pts)
    assert len(out[60].tracks) == 2  # both tracked while apart
    first = out[4].tracks[0].track_id
    assert [trk.track_id for trk in out[-1].tracks] == [first]


def test_a_non_finite_stamp_is_an_error():
    tr = Tracker()
    tr.step(1.0, np.zeros((0, 3)), np.zeros((0, 3, 3)))
    for stamp in (float("nan"), float("inf")):
        # (NaN passed the time-going-back test and turned every track into NaN.)
        with pytest.raises(TrackingError, match="not a finite time"):
            tr.step(stamp, np.zeros((0, 3)), np.zeros((0, 3, 3)))
    assert tr.stamp == 1.0


def test_points_whose_covariance_is_not_positive_definite_are_ignored():
    tr = Tracker(TrackingParams(min_measurement_sigma=0.0, report_tentative=True))
    p = np.array([[1.0, 2.0, 20.0]])
    bad = [np.zeros((1, 3, 3)), -np.eye(3)[None], np.diag([1.0, 1.0, 0.0])[None]]
    for k, R in enumerate(bad):
        # (A zero covariance twice at one stamp made S singular: LinAlgError; a negative
        # one a math domain error.)
        tr.step(0.0, p, R)
        tr.step(0.0, p, R)
        assert len(tr.tracks) == 0, k
    tr.step(0.0, p, _cov(1))
    assert len(tr.tracks) == 1
