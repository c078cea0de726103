# Yang et al. 2016 (NIR camera array for UAV auto-landing), simulated: two 808 nm NIR
# cameras on either side of the runway, 20 m baseline, looking up the approach; a
# fixed-wing UAV with a NIR laser lamp flies a 6 deg glide slope from 500 m, lands and
# rolls out. The paper's GS3 cameras are 2048x2048 behind 35 mm lenses (~18 deg); this
# scenario uses 1280x1024 and a wider 34 deg lens so touchdown stays in view.
# Runway edge lights are world-fixed clutter; a car's headlight reflection crosses cam1.
name: runway_landing_2cam
description: 2 NIR cameras, 20 m baseline, 1280x1024 @ 30 fps; glide-slope landing from 500 m
duration: 30.0
seed: 1
truth_rate: 100.0

scene:
  mode: nir
  bits: 8
  background: 0.5
  read_noise: 0.5
  gain: 0.05
  psf_sigma: 0.9
  reference_range: 100.0
  extinction: 0.0002      # 1/m: light haze
  glints:
    - {position: [-15.0, 0.0, 0.3], flux: 1200.0, flicker: 0.05}
    - {position: [15.0, 0.0, 0.3], flux: 1200.0, flicker: 0.05}
    - {position: [-15.0, 60.0, 0.3], flux: 1200.0, flicker: 0.05}
    - {position: [15.0, 60.0, 0.3], flux: 1200.0, flicker: 0.05}
    - {camera: right, uv: [1250.0, 700.0], velocity: [-60.0, 2.0], flux: 3000.0, start: 5.0, end: 25.0, sigma: 1.5}

cameras:
  - name: left
    model: plumb_bob
    resolution: [1280, 1024]
    fov_deg: 34.0
    distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]
    rate: 30.0
    position: [-10.0, 110.0, 1.5]
    look_at: [0.0, -250.0, 28.0]
  - name: right
    model: plumb_bob
    resolution: [1280, 1024]
    fov_deg: 34.0
    distortion: [-0.045, 0.008, 0.0, 0.0, 0.0]
    rate: 30.0
    phase: 0.004            # software-triggered: a few ms apart
    position: [10.0, 110.0, 1.5]
    look_at: [0.0, -250.0, 28.0]

uavs:
  - id: 1
    glide_slope:
      threshold: [0.0, 0.0, 0.0]
      heading_deg: 0.0
      angle_deg: 6.0
      start_distance: 500.0
      speed: 18.0
      aim_distance: 30.0
      rollout_decel: 4.0
      lateral_offset: 4.0
      wobble: 2.0
      wobble_period: 9.0
    lamp: 8000.0
