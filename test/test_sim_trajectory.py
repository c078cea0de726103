"""Simulated flight paths: positions where the geometry says, velocities their derivatives."""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.sim.trajectory import Circle, GlideSlope, TrajectoryError, Waypoints, sample


def numeric_velocity(traj, t, h=1e-5):
    return (traj.position(t + h) - traj.position(t - h)) / (2 * h)


TRAJECTORIES = [
    Waypoints([[0, 0, 10], [100, 0, 20], [100, 50, 20]], [10.0, 5.0]),
    GlideSlope([0, 0, 0], heading_deg=30.0, angle_deg=6.0, start_distance=400, speed=18, wobble=2.0,
               lateral_offset=3.0),
    Circle([10, 20, 50], radius=40.0, speed=12.0, clockwise=True, phase_deg=45.0, climb_rate=0.5),
]  # fmt: skip


@pytest.mark.parametrize("traj", TRAJECTORIES, ids=["waypoints", "glide_slope", "circle"])
def test_velocity_is_the_derivative_of_position(traj):
    # away from the waypoint corners (t = 10.2 s) and touchdown (22.2 s)
    t = np.array([1.0, 3.3, 7.7, 14.0, 19.5])
    np.testing.assert_allclose(traj.velocity(t), numeric_velocity(traj, t), atol=1e-4)


def test_waypoints_are_flown_at_the_leg_speeds():
    traj = Waypoints([[0, 0, 10], [100, 0, 10], [100, 50, 10]], [10.0, 5.0], start=2.0)
    assert traj.period == pytest.approx(10.0 + 10.0)
    np.testing.assert_allclose(traj.position([2.0, 7.0, 12.0, 17.0, 22.0]),
                               [[0, 0, 10], [50, 0, 10], [100, 0, 10], [100, 25, 10], [100, 50, 10]])  # fmt: skip
    np.testing.assert_allclose(traj.velocity([5.0, 15.0]), [[10, 0, 0], [0, 5, 0]])
    # after the last waypoint it hovers there until it leaves the scene at `end`
    np.testing.assert_allclose(traj.state(30.0)[0], [[100, 50, 10]])
    np.testing.assert_allclose(traj.state(30.0)[1], [[0, 0, 0]])
    assert list(traj.active([1.9, 2.0, 22.0, 1e6])) == [False, True, True, True]
    gone = Waypoints([[0, 0, 10], [100, 0, 10]], 10.0, end=12.0)
    assert list(gone.active([11.9, 12.1])) == [True, False]


def test_looping_waypoints_repeat():
    traj = Waypoints([[0, 0, 10], [30, 0, 10], [30, 40, 10]], 10.0, loop=True)
    assert traj.period == pytest.approx(12.0)  # 30 + 40 + 50 m at 10 m/s
    np.testing.assert_allclose(traj.position([1.0, 13.0, 25.0]), [[10, 0, 10]] * 3)


def test_glide_slope_descends_at_its_angle_onto_the_aim_point():
    traj = GlideSlope([0, 0, 0], heading_deg=0.0, angle_deg=5.0, start_distance=500, speed=20, aim_distance=40,
                      rollout_decel=4.0)  # fmt: skip
    p0 = traj.position(0.0)[0]
    np.testing.assert_allclose(p0, [0, 40 - 500, 500 * np.tan(np.radians(5.0))], atol=1e-9)
    pt = traj.position(25.0)[0]  # 500 m at 20 m/s: touchdown
    np.testing.assert_allclose(pt, [0, 40, 0], atol=1e-9)
    v = traj.velocity(10.0)[0]
    assert np.degrees(np.arctan2(-v[2], v[1])) == pytest.approx(5.0)
    # roll-out: 20 m/s braking at 4 m/s^2 stops after 5 s and 50 m
    assert traj.end == pytest.approx(30.0)
    np.testing.assert_allclose(traj.position(30.0)[0], [0, 90, 0], atol=1e-9)
    np.testing.assert_allclose(traj.velocity(29.999)[0], [0, 0.004, 0], atol=1e-6)


def test_glide_slope_heading_is_compass_style():
    traj = GlideSlope([0, 0, 0], heading_deg=90.0, start_distance=100, speed=10)
    v = traj.velocity(1.0)[0]
    assert v[0] == pytest.approx(10.0) and abs(v[1]) < 1e-12  # landing towards the east


def test_circle_keeps_radius_and_speed_and_turns_the_right_way():
    traj = Circle([0, 0, 30], radius=50.0, speed=10.0, clockwise=True)
    t = np.linspace(0, 60, 61)
    p, v = traj.state(t)
    np.testing.assert_allclose(np.linalg.norm(p[:, :2], axis=1), 50.0)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 10.0)
    # clockwise from above: angular momentum about +z is negative
    assert np.all(p[:, 0] * v[:, 1] - p[:, 1] * v[:, 0] < 0)


def test_sample_stacks_several_uavs():
    pos, vel, act = sample(TRAJECTORIES, np.array([0.0, 1.0]))
    assert pos.shape == (3, 2, 3) and vel.shape == (3, 2, 3) and act.shape == (3, 2) and act.all()


@pytest.mark.parametrize(
    "make,match",
    [
        (lambda: Waypoints([[0, 0, 0]], 1.0), "at least 2 points"),
        (lambda: Waypoints([[0, 0, 0], [1, 0, 0]], -1.0), "speed: must be positive"),
        (lambda: GlideSlope([0, 0, 0], 0.0, angle_deg=60.0), "angle_deg"),
        (lambda: Circle([0, 0, 0], radius=0.0, speed=1.0), "radius"),
    ],
)
def test_bad_parameters_are_named(make, match):
    with pytest.raises(TrajectoryError, match=match):
        make()
