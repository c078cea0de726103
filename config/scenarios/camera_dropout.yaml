# Robustness: three NIR cameras watch a UAV circle; camera c1 loses its link from 6 s to
# 11 s (no frames), camera c2's lens is covered from 13 s to 16 s (frames arrive dark),
# and c0 drops 3 % of its frames at random. A tracker should coast on two views and
# never on one.
name: camera_dropout
description: 3 NIR cameras, 800x600 @ 25 fps; c1 outage 6-11 s, c2 dark 13-16 s, c0 3 % drops
duration: 20.0
seed: 11
truth_rate: 100.0

scene:
  mode: nir
  background: 1.0
  read_noise: 0.6
  gain: 0.05
  psf_sigma: 0.8

cameras:
  - {name: c0, model: plumb_bob, resolution: [800, 600], fov_deg: 60.0, rate: 25.0, drop_rate: 0.03,
     position: [-20.0, 0.0, 1.5], look_at: [0.0, 80.0, 40.0]}
  - {name: c1, model: plumb_bob, resolution: [800, 600], fov_deg: 60.0, rate: 25.0, phase: 0.01,
     outages: [[6.0, 11.0]], position: [20.0, 0.0, 1.5], look_at: [0.0, 80.0, 40.0]}
  - {name: c2, model: rational_polynomial, resolution: [800, 600], fov_deg: 65.0, rate: 25.0, phase: 0.02,
     distortion: [0.05, -0.02, 0.0, 0.0, 0.0, 0.01, -0.005, 0.0],
     dark: [[13.0, 16.0]], position: [0.0, -15.0, 3.0], look_at: [0.0, 80.0, 40.0]}

uavs:
  - id: 1
    circle: {center: [0.0, 80.0, 40.0], radius: 30.0, speed: 10.0, clockwise: true}
    lamp: 6000.0
