# Node tracker: /uav/observations -> /uav/tracks, /uav/pose, /uav/pose_cov, /uav/odom, /uav/markers.
# The offline commands (triangulate, replay) read the same section.
tracker:
  ros__parameters:
    # Motion limits of the UAVs: process noise (sigma = max_acceleration / 2) and false-target tests.
    max_speed: 40.0                 # m/s
    max_acceleration: 20.0          # m/s^2
    max_turn_deg: 60.0              # deg of heading change within one confirmation window
    # 3D association (NIR landing paper eqs. 11-12), Hungarian with a gate.
    metric: "mahalanobis"           # mahalanobis or euclidean
    gate_mahalanobis: 16.27         # squared Mahalanobis distance (chi-square 3 dof, 99.9 %)
    gate_euclidean: 1.0             # m, when metric is euclidean
    # Track life.
    confirm_hits: 3                 # M ...
    confirm_window: 5               # ... of N steps to confirm a tentative track
    max_misses: 30                  # a confirmed track is deleted at its K-th consecutive miss
    max_coast_time: 1.0             # s without a hit deletes a confirmed track
    max_sigma: 3.0                  # m of position uncertainty deletes a track
    birth_exclusion: 0.5            # m; no track born this close to another; of two this close the younger goes
    initial_speed_sigma: 0.0        # m/s for a newborn track; 0 = max_speed / 2
    min_measurement_sigma: 0.002    # m, floor on the triangulation's per-axis sigma
    report_tentative: false         # publish tentative tracks too
    # Ground lights (runway edge lights, reflections): a new track below static_max_z is
    # confirmed only once static_time of hits shows it moves; one standing still is
    # dropped and no track is born within static_radius of it again.
    static_speed: 0.3               # m/s; 0 = off (UAVs that hover low)
    static_time: 1.0                # s
    static_max_z: 2.0               # m, world z
    static_radius: 1.0              # m
    triangulation:
      method: "lm"                  # lm: DLT + Levenberg-Marquardt; rays: weighted ray intersection (near-ML, faster on large rigs)
      sigma_px: 0.5                 # px, detection noise; scales the covariance
      robust: true                  # drop a view far off the rest and re-solve
      max_rms_px: 3.0               # px; groups triangulating worse are dropped
      consistency: 0.999            # chi-square quantile of residuals / sigma_px^2 (0 = off; use 0
                                    # with associator framesets.mode nearest: sync errors)
      min_views: 2                  # fewest inlier views
      # The solver settings of the triangulation module (max_iterations, step_tolerance_px,
      # initial_damping, min_parallax_deg, robust_sigma, robust_gate_px) may be set here too;
      # left out, its own defaults apply.
    selection:                      # which track goes to /uav/pose (selection module)
      policy: "longest"             # id, longest or approach
      target_id: -1
      hold_time: 1.0
      switch_margin: 3.0
      switch_delay: 0.5
