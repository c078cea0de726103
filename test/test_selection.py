"""Target selection for /uav/pose: the documented policies and their hysteresis."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_camera_array.config import ConfigError, from_parameters
from uav_camera_array.selection import (
    ApproachPath,
    SelectionParams,
    TargetSelector,
    approach_distance,
)
from uav_camera_array.types import TrackEstimate, TrackSet


def track(tid: int, stamp: float, position, confirmed: bool = True) -> TrackEstimate:
    return TrackEstimate(stamp, tid, position, np.zeros(3), np.eye(6) * 0.01, confirmed)


def tset(stamp: float, *tracks: TrackEstimate) -> TrackSet:
    return TrackSet(stamp, tuple(tracks))


def anywhere(**kw) -> SelectionParams:
    """Settings whose candidates need not have moved (the policy tests use fixed points)."""
    return SelectionParams(min_travel=0.0, **kw)


def on_path(path: ApproachPath, along: float, offset: float = 0.0) -> np.ndarray:
    """A point ``along`` metres up the glide path, ``offset`` metres to its side."""
    az, gs = math.radians(path.azimuth_deg), math.radians(path.glide_slope_deg)
    d = np.array([math.cos(gs) * math.cos(az), math.cos(gs) * math.sin(az), math.sin(gs)])
    side = np.array([-math.sin(az), math.cos(az), 0.0])  # horizontal, perpendicular to d
    return np.asarray(path.touchdown) + along * d + offset * side


def test_approach_distance_is_the_perpendicular_offset_from_the_glide_path():
    path = ApproachPath(touchdown=(10.0, 5.0, 0.0), azimuth_deg=90.0, glide_slope_deg=5.0)
    pts = np.stack([on_path(path, 100.0, 0.0), on_path(path, 80.0, 7.5), on_path(path, 40.0, -2.0)])
    np.testing.assert_allclose(approach_distance(pts, path), [0.0, 7.5, 2.0], atol=1e-9)


def test_approach_distance_behind_the_touchdown_point_is_to_the_point():
    path = ApproachPath(touchdown=(0.0, 0.0, 0.0), azimuth_deg=180.0, glide_slope_deg=6.0)
    # Past the threshold (east of it, on the runway side), 4 m away and 3 m up.
    np.testing.assert_allclose(approach_distance([[4.0, 0.0, 3.0]], path), [5.0])


def test_longest_policy_picks_the_track_confirmed_first():
    sel = TargetSelector(anywhere(policy="longest"))
    assert sel.select(tset(0.0, track(7, 0.0, [0, 0, 10]))).track_id == 7
    chosen = sel.select(tset(0.1, track(3, 0.1, [5, 0, 10]), track(7, 0.1, [0, 0, 10])))
    assert chosen.track_id == 7


def test_tentative_tracks_are_never_selected():
    sel = TargetSelector(anywhere(policy="longest"))
    assert sel.select(tset(0.0, track(1, 0.0, [0, 0, 10], confirmed=False))) is None


def test_a_briefly_lost_target_is_held_and_not_handed_to_another_track():
    sel = TargetSelector(anywhere(policy="longest", hold_time=0.5))
    sel.select(tset(0.0, track(1, 0.0, [0, 0, 10])))
    sel.select(tset(0.1, track(1, 0.1, [0, 0, 10]), track(2, 0.1, [9, 0, 10])))
    # Track 1 misses two frame sets (0.2 s < hold_time): nothing rather than track 2.
    assert sel.select(tset(0.2, track(2, 0.2, [9, 0, 10]))) is None
    assert sel.select(tset(0.3, track(2, 0.3, [9, 0, 10]))) is None
    assert sel.select(tset(0.4, track(1, 0.4, [0, 0, 10]), track(2, 0.4, [9, 0, 10]))).track_id == 1
    assert sel.switches == 0


def test_a_target_lost_for_longer_than_the_hold_time_is_replaced():
    sel = TargetSelector(anywhere(policy="longest", hold_time=0.5))
    sel.select(tset(0.0, track(1, 0.0, [0, 0, 10]), track(2, 0.0, [9, 0, 10])))
    assert sel.select(tset(0.3, track(2, 0.3, [9, 0, 10]))) is None
    assert sel.select(tset(0.6, track(2, 0.6, [9, 0, 10]))).track_id == 2
    assert sel.switches == 1


def test_id_policy_publishes_only_the_configured_track():
    sel = TargetSelector(anywhere(policy="id", target_id=4))
    assert sel.select(tset(0.0, track(1, 0.0, [0, 0, 10]))) is None
    assert sel.select(tset(0.1, track(1, 0.1, [0, 0, 10]), track(4, 0.1, [3, 0, 10]))).track_id == 4


def test_approach_policy_prefers_the_track_on_the_glide_path():
    path = ApproachPath(touchdown=(0.0, 0.0, 0.0), azimuth_deg=180.0, glide_slope_deg=6.0)
    sel = TargetSelector(anywhere(policy="approach", approach=path))
    circuit = track(1, 0.0, on_path(path, 200.0, 25.0))  # downwind, 25 m off the path
    final = track(2, 0.0, on_path(path, 150.0, 1.0))
    assert sel.select(tset(0.0, circuit, final)).track_id == 2


def test_approach_policy_ignores_tracks_beyond_max_distance():
    path = ApproachPath(max_distance=10.0)
    sel = TargetSelector(anywhere(policy="approach", approach=path))
    assert sel.select(tset(0.0, track(1, 0.0, on_path(path, 100.0, 15.0)))) is None


def test_approach_challenger_must_be_better_by_the_margin_for_the_delay():
    path = ApproachPath(touchdown=(0.0, 0.0, 0.0), max_distance=50.0)
    params = anywhere(policy="approach", switch_margin=3.0, switch_delay=0.5, approach=path)
    sel = TargetSelector(params)
    assert sel.select(tset(0.0, track(1, 0.0, on_path(path, 100, 6.0)))).track_id == 1
    # A challenger 2 m closer (inside the margin) never takes over.
    for k in range(1, 11):
        t = 0.1 * k
        got = sel.select(
            tset(t, track(1, t, on_path(path, 100, 6.0)), track(2, t, on_path(path, 90, 4.0)))
        )
        assert got.track_id == 1
    # 5 m closer: takes over only once it has been better for switch_delay.
    picks = []
    for k in range(11, 20):
        t = 0.1 * k
        got = sel.select(
            tset(t, track(1, t, on_path(path, 100, 6.0)), track(2, t, on_path(path, 90, 1.0)))
        )
        picks.append((round(t - 1.1, 3), got.track_id))
    assert [tid for dt, tid in picks if dt < 0.5] == [1] * 5
    assert [tid for dt, tid in picks if dt >= 0.5] == [2] * 4
    assert sel.switches == 1


def test_approach_target_that_leaves_the_path_is_replaced_at_once():
    path = ApproachPath(max_distance=10.0)
    sel = TargetSelector(anywhere(policy="approach", approach=path, switch_delay=5.0))
    sel.select(
        tset(0.0, track(1, 0.0, on_path(path, 100, 0.0)), track(2, 0.0, on_path(path, 120, 8.0)))
    )
    got = sel.select(
        tset(0.1, track(1, 0.1, on_path(path, 100, 40.0)), track(2, 0.1, on_path(path, 120, 8.0)))
    )
    assert got.track_id == 2


def test_time_going_backwards_starts_afresh():
    sel = TargetSelector(anywhere(policy="longest"))
    sel.select(tset(10.0, track(1, 10.0, [0, 0, 10])))
    assert sel.select(tset(0.0, track(5, 0.0, [0, 0, 10]))).track_id == 5


def test_parameters_build_from_ros_names_and_reject_bad_values():
    params = from_parameters(
        SelectionParams,
        {
            "policy": "approach",
            "approach.touchdown": [1.0, 2.0, 0.5],
            "approach.glide_slope_deg": 4.0,
        },
        "tracker",
    )
    assert params.approach.touchdown == (1.0, 2.0, 0.5)
    with pytest.raises(ConfigError, match="policy"):
        from_parameters(SelectionParams, {"policy": "nearest"}, "tracker")
    with pytest.raises(ConfigError, match="touchdown"):
        from_parameters(SelectionParams, {"approach.touchdown": [1.0, 2.0]}, "tracker")
    with pytest.raises(ConfigError, match="target_id"):
        from_parameters(SelectionParams, {"policy": "id"}, "tracker")


def test_a_static_light_is_never_the_target_however_old():
    sel = TargetSelector(SelectionParams(policy="longest", min_travel=2.0))
    light = lambda t: track(1, t, [-15.0, 0.0, 0.3])  # noqa: E731 - a runway edge light
    assert sel.select(tset(0.0, light(0.0))) is None
    # The UAV arrives later, flying at 10 m/s: a candidate once 2 m from where it was confirmed.
    got = [
        sel.select(tset(t, light(t), track(2, t, [0.0, -300.0 + 10.0 * t, 30.0])))
        for t in np.arange(1.0, 1.5, 0.05)
    ]
    ids = [None if g is None else g.track_id for g in got]
    assert ids[:4] == [None] * 4  # 0.0-1.5 m travelled
    assert set(ids[4:]) == {2}  # from 2 m on
    assert (
        sel.select(tset(2.0, light(2.0))) is None
    )  # the UAV lost: the light still never stands in


def test_min_travel_does_not_restrict_an_explicit_id():
    sel = TargetSelector(SelectionParams(policy="id", target_id=1, min_travel=2.0))
    assert sel.select(tset(0.0, track(1, 0.0, [-15.0, 0.0, 0.3]))).track_id == 1
