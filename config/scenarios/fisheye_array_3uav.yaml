# After the ground random fisheye camera array for anti-UAV surveillance: four
# upward-looking equidistant fisheye cameras scattered over a field (30-60 m apart),
# visible light, three UAVs below 60 m (one circling, one flying a survey pattern, one
# passing through). UAVs are dark silhouettes against a sky with drifting clouds; their
# image size follows their range. The paper's cameras are 1920x1080 @ 30 fps; this
# scenario uses 1280x720 @ 15 fps so a 20 s run stays a few hundred MB.
name: fisheye_array_3uav
description: 4 upward fisheye cameras, visible light, 3 UAVs, 1280x720 @ 15 fps, 20 s
duration: 20.0
seed: 3
truth_rate: 60.0

scene:
  mode: visible
  bits: 8
  read_noise: 0.8
  gain: 0.004
  psf_sigma: 0.8
  sky_zenith: 140.0
  sky_horizon: 205.0
  ground: 55.0
  cloud_cover: 0.35
  cloud_contrast: 45.0
  cloud_scale: 90.0
  cloud_drift: [6.0, 1.5]
  uav_contrast: 0.75

cameras:
  - {name: fe0, model: equidistant, resolution: [1280, 720], fov_deg: 200.0,
     distortion: [0.02, -0.005, 0.001, 0.0], rate: 15.0,
     position: [0.0, 0.0, 1.0], look_at: [0.0, 0.0, 100.0], up: [0.0, 1.0, 0.0]}
  - {name: fe1, model: equidistant, resolution: [1280, 720], fov_deg: 200.0,
     distortion: [0.018, -0.004, 0.0008, 0.0], rate: 15.0, phase: 0.021,
     position: [42.0, 8.0, 1.2], look_at: [42.0, 8.0, 100.0], up: [0.3, 1.0, 0.0]}
  - {name: fe2, model: equidistant, resolution: [1280, 720], fov_deg: 200.0,
     distortion: [0.021, -0.006, 0.0012, 0.0], rate: 15.0, phase: 0.037,
     position: [15.0, 51.0, 0.8], look_at: [15.0, 51.0, 100.0], up: [-0.5, 1.0, 0.0]}
  - {name: fe3, model: equidistant, resolution: [1280, 720], fov_deg: 200.0,
     distortion: [0.019, -0.005, 0.001, 0.0], rate: 15.0, phase: 0.052, jitter: 0.001,
     position: [-28.0, 33.0, 1.5], look_at: [-28.0, 33.0, 100.0], up: [1.0, 0.2, 0.0]}

uavs:
  - id: 1
    circle: {center: [8.0, 25.0, 35.0], radius: 25.0, speed: 8.0, clockwise: false}
    size: 0.6
  - id: 2
    waypoints:
      points: [[-30.0, -10.0, 45.0], [40.0, -10.0, 45.0], [40.0, 10.0, 45.0], [-30.0, 10.0, 45.0],
               [-30.0, 30.0, 50.0], [40.0, 30.0, 50.0]]
      speed: 7.0
    size: 0.45
  - id: 3
    waypoints:
      points: [[-80.0, 60.0, 25.0], [90.0, 0.0, 55.0]]
      speed: 9.0
      start: 1.0
    size: 0.9
