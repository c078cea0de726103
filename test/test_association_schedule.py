"""Tracked frame sets: groups grown from the tracks' predictions, the full search on a schedule.

Between full searches (every ``full_search_period`` seconds) the associator
looks only where the confirmed tracks are predicted; it searches the whole
frame set again at once when a prediction finds no group, while the last full
search found a group no track predicted (a UAV being confirmed), and when no
track is predicted at all.
"""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.association import (
    AssociationParams,
    Associator,
    AssociatorStage,
    FrameSet,
)
from uav_camera_array.calibration.io import Rig
from uav_camera_array.sim.detection_level import (
    DetectorModel,
    LinearTrajectory,
    crossing_circles,
    ring_rig,
    simulate_detections,
)
from uav_camera_array.tracking import TrackerStage
from uav_camera_array.types import DetectionFrame, Detections

SIGMA_PX = 0.5
RATE = 30.0  # Hz, the simulated cameras' (triggered together)
EVERY_FIFTH = 4.5 / RATE  # s: a period that searches every fifth frame set


def _sets(frames) -> list[FrameSet]:
    by: dict[float, dict] = {}
    for f in frames:
        by.setdefault(f.stamp, {})[f.camera] = f
    return [FrameSet(t, by[t]) for t in sorted(by)]


def _rows(obs) -> set[tuple[int, float, float]]:
    return {(int(c), float(u), float(v)) for c, (u, v) in zip(obs.camera, obs.uv)}


def _groups(obs) -> set[frozenset]:
    """Each group as the set of its (camera, u, v) sightings (group numbers aside)."""
    return {
        frozenset(
            (int(c), float(u), float(v))
            for c, (u, v) in zip(obs.camera[obs.group == g], obs.uv[obs.group == g])
        )
        for g in np.unique(obs.group)
    }


@pytest.fixture(scope="module")
def flight():
    """4 cameras, 5 crossing UAVs, 20 false detections per camera and frame, 30 Hz, 2 s."""
    cams = ring_rig(4)
    traj = crossing_circles(5)
    sim = simulate_detections(cams, traj, 2.0, DetectorModel(SIGMA_PX, 0.0, 20.0), seed=5)
    return cams, traj, _sets(sim.frames)


def _truth(traj, stamp: float) -> np.ndarray:
    return np.vstack([t.position(stamp) for t in traj])


def _run(cams, sets, period: float):
    """Association and tracking over ``sets``; the stages and each set's observations."""
    tracker = TrackerStage(Rig(cams), {"triangulation": {"sigma_px": SIGMA_PX}})
    assoc = AssociatorStage(Rig(cams), {"full_search_period": period}, predictor=tracker.predict)
    out = []
    for fs in sets:
        obs = assoc.process(fs)
        tracker.push(obs)
        out.append(obs)
    return assoc, tracker, out


def test_without_the_search_the_predictions_alone_seed_the_groups(flight):
    cams, traj, sets = flight
    assoc = Associator(cams, AssociationParams())
    for fs in sets[::6]:
        preds = _truth(traj, fs.stamp)
        full = assoc.associate(fs, preds)
        tracked = assoc.associate(fs, preds, search=False)
        assert assoc.stats.groups == assoc.stats.predicted == 5
        # The predicted groups of the full search are exactly the tracked pass's groups.
        assert _groups(tracked) <= _groups(full)
        assert len(_groups(tracked)) == 5


def test_without_the_search_and_without_predictions_there_are_no_groups(flight):
    cams, _, sets = flight
    assoc = Associator(cams, AssociationParams())
    assert len(assoc.associate(sets[0], None, search=False)) == 0
    assert len(assoc.associate(sets[0], np.zeros((0, 3)), search=False)) == 0


def test_with_period_zero_every_frame_set_is_searched(flight):
    cams, _, sets = flight
    assoc, _, _ = _run(cams, sets, 0.0)
    assert assoc.full_searches == assoc.framesets == len(sets)


def test_while_tracking_the_full_search_runs_once_per_period(flight):
    cams, _, sets = flight
    every, _, _ = _run(cams, sets, 0.0)
    sched, _, _ = _run(cams, sets, EVERY_FIFTH)
    # Until the five tracks are confirmed every set is searched; from then on one in five.
    assert sched.full_searches < 0.45 * len(sets)
    assert sched.full_searches >= len(sets) // 5
    assert every.full_searches == len(sets)


def test_the_schedule_tracks_the_same_uavs_as_searching_every_frame_set(flight):
    cams, traj, sets = flight
    _, t_every, obs_every = _run(cams, sets, 0.0)
    _, t_sched, obs_sched = _run(cams, sets, EVERY_FIFTH)
    a = t_every.tracker.track_set().tracks
    b = t_sched.tracker.track_set().tracks
    assert len(a) == len(b) == 5
    # The same track ids at nearly the same places (the filters saw the same sightings
    # of the tracked UAVs, bar a rare clutter-borne difference).
    pa = {t.track_id: t.position for t in a}
    pb = {t.track_id: t.position for t in b}
    assert pa.keys() == pb.keys()
    for k in pa:
        assert np.linalg.norm(pa[k] - pb[k]) < 0.01
    truth = _truth(traj, sets[-1].stamp)
    for p in pb.values():
        assert np.min(np.linalg.norm(truth - p, axis=1)) < 0.1
    # Past the start-up, the tracked UAVs' sightings are the same in both runs.
    same = [_rows(x) == _rows(y) for x, y in zip(obs_every[30:], obs_sched[30:])]
    assert np.mean(same) >= 0.95


def _with_late_uav(cams, start: float):
    """One UAV tracked from the start and a second one appearing at ``start`` s."""
    first = simulate_detections(
        cams,
        [LinearTrajectory((-10.0, 0.0, 25.0), (4.0, 0.0, 0.0))],
        2.0,
        DetectorModel(SIGMA_PX, 0.0, 10.0),
        seed=3,
    )
    late = simulate_detections(
        cams,
        [LinearTrajectory((5.0, 8.0, 30.0), (0.0, -3.0, 0.0))],
        2.0,
        DetectorModel(SIGMA_PX, 0.0, 0.0),
        seed=4,
    )
    extra = {(f.camera, f.stamp): f for f in late.frames if f.stamp >= start}
    frames = []
    for f in first.frames:
        g = extra.get((f.camera, f.stamp))
        if g is not None:
            d = f.detections
            e = g.detections
            f = DetectionFrame(
                f.camera,
                f.stamp,
                Detections(
                    np.vstack([d.uv, e.uv]),
                    np.concatenate([d.area, e.area]),
                    np.concatenate([d.intensity, e.intensity]),
                ),
            )
        frames.append(f)
    return _sets(frames)


def test_a_new_uav_is_grouped_within_one_period_of_appearing():
    cams = ring_rig(4)
    start = 1.0
    sets = _with_late_uav(cams, start)
    assoc, tracker, out = _run(cams, sets, EVERY_FIFTH)
    first_seen = next(i for i, fs in enumerate(sets) if fs.stamp >= start)
    found = next(i for i, obs in enumerate(out) if i >= first_seen and obs.n_groups == 2)
    assert sets[found].stamp - sets[first_seen].stamp <= EVERY_FIFTH
    # Found once, it is grouped in every frame set after (searched until confirmed).
    assert all(obs.n_groups == 2 for obs in out[found:])
    assert len(tracker.tracker.track_set().tracks) == 2


def test_a_prediction_that_finds_no_group_brings_the_full_search_at_once(flight):
    cams, traj, sets = flight
    bad = np.array([0.0, 0.0, 8.0])  # a track 8 m off one UAV: its prediction finds nothing

    def predictor(stamp):
        p = _truth(traj, stamp)
        p[0] += bad
        return p

    stage = AssociatorStage(Rig(cams), {"full_search_period": 1000.0}, predictor=predictor)
    assoc = Associator(cams, AssociationParams())
    for fs in sets[:10]:
        got = stage.process(fs)
        want = assoc.associate(fs, predictor(fs.stamp))
        assert _groups(got) == _groups(want)
        # The UAV the bad prediction missed is still grouped, in at least three views.
        uv0 = np.vstack([c.project(_truth(traj, fs.stamp)[:1]) for c in cams])
        near = np.linalg.norm(got.uv - uv0[got.camera], axis=1) < 2.0
        assert np.bincount(got.group[near]).max() >= 3
    assert stage.full_searches == 10


def test_the_period_is_a_validated_parameter():
    from uav_camera_array.config import ConfigError

    with pytest.raises(ConfigError, match="full_search_period"):
        AssociatorStage(Rig(ring_rig(2)), {"full_search_period": -1.0})


def test_a_rig_slower_than_the_period_searches_every_frame_set(flight):
    # 30 Hz frame sets are 33 ms apart: a 20 ms period searches each one.
    cams, _, sets = flight
    assoc, _, _ = _run(cams, sets, 0.02)
    assert assoc.full_searches == len(sets)
