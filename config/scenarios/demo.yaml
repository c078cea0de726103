# The bundled sample recording (bags/ is made from this file by the simulator).
# Three NIR cameras beside a runway watch one UAV land on a 6 deg glide slope while a
# second one circles over the approach. Dark, low-noise NIR frames keep the PNG bag
# small (<= 20 MB for 20 s) while still needing sub-pixel spot detection.
name: demo
description: 3 NIR cameras, 640x512 @ 20 fps; a glide-slope landing and a circling UAV, 20 s
duration: 20.0
seed: 7
start_time: 1700000000.0
truth_rate: 100.0

scene:
  mode: nir
  bits: 8
  background: 0.0        # DN: black level after the 808 nm filter at dusk
  read_noise: 0.25       # DN: most dark pixels read 0, as behind a narrow 808 nm filter
  gain: 0.05             # DN per photo-electron: shot noise of the spots
  psf_sigma: 0.8         # px
  reference_range: 100.0 # lamp fluxes are given at this range
  glints:
    # A runway edge light: world-fixed clutter every camera sees on the ground.
    - position: [-15.0, 0.0, 0.3]
      flux: 1500.0
      flicker: 0.1

cameras:
  - name: cam0
    model: plumb_bob
    resolution: [640, 512]
    fov_deg: 50.0
    distortion: [-0.08, 0.02, 0.0, 0.0, 0.0]
    rate: 20.0
    position: [-12.0, 90.0, 1.5]
    look_at: [0.0, -200.0, 35.0]
  - name: cam1
    model: plumb_bob
    resolution: [640, 512]
    fov_deg: 50.0
    distortion: [-0.07, 0.015, 0.0, 0.0, 0.0]
    rate: 20.0
    phase: 0.013          # not triggered together with cam0
    clock_offset: 0.0
    position: [12.0, 90.0, 1.5]
    look_at: [0.0, -200.0, 35.0]
  - name: cam2
    model: plumb_bob
    resolution: [640, 512]
    fov_deg: 55.0
    rate: 20.0
    phase: 0.027
    jitter: 0.0005
    drop_rate: 0.01
    position: [-35.0, 40.0, 3.0]
    look_at: [0.0, -200.0, 40.0]

uavs:
  - id: 1
    glide_slope:
      threshold: [0.0, 0.0, 0.0]
      heading_deg: 0.0     # landing towards +y (north)
      angle_deg: 6.0
      start_distance: 330.0
      speed: 18.0
      aim_distance: 30.0
      rollout_decel: 4.0
      wobble: 1.5
      wobble_period: 7.0
    lamp: 5000.0
  - id: 2
    circle:
      center: [10.0, -170.0, 55.0]
      radius: 50.0
      speed: 13.0
      clockwise: true
      phase_deg: 90.0
    lamp: 4000.0
