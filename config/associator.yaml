# Node associator: /<camera>/detections -> /uav/observations (multi-view groups).
# The offline commands (triangulate, replay) read the same section.
# Pixels are raw image pixels; times in seconds; distances in metres.
associator:
  ros__parameters:
    framesets:
      # Cameras are free-running (own rates, own phases): frames are grouped by stamp.
      #   interpolate: each camera's detections are moved to the reference exposure along
      #                2D tracklets between its bracketing frames (no sync error)
      #   nearest:     each camera's frame nearest the reference exposure, within tolerance
      mode: "interpolate"
      tolerance: 0.003              # s; a frame this close joins a set as it is (nearest: ~half a frame)
      max_latency: 0.1              # s (in stamps); a set goes out without a camera this late
      reference_camera: ""          # whose exposures stamp the sets; "" = first live camera
      max_interpolation_gap: 0.1    # s; longest gap between two frames to interpolate across (> frame interval)
      tracklet_gate_px: 25.0        # px; largest image motion of a UAV between two frames
    # Symmetric epipolar transfer error (NIR landing paper eq. 5), matching matrix (eq. 6).
    epipolar_metric: "sphere"       # sphere: on the viewing sphere (any lens); image: undistorted px
    epipolar_gate_px: 4.0           # px, sum over both images
    reprojection_gate_px: 3.0       # px; views within this of the group's point join the group
    min_views: 3                    # views for a group no track predicted (capped at cameras present)
    min_views_predicted: 2          # views for a group next to a tracked UAV's prediction
    prediction_radius: 1.0          # m; a group this close to a prediction counts as predicted
    prediction_max_age: 0.5         # s; older /uav/tracks predictions are ignored
    min_range: 0.5                  # m in front of both cameras
    max_range: 0.0                  # m from the nearest camera; 0 = no limit
    min_parallax_deg: 0.2           # deg between two rays for their crossing to seed a group
    max_detections: 400             # per camera and frame, largest by area; the rest is dropped
    # Tracked UAVs are found from their predictions; the search over every camera pair (new
    # UAVs) runs every full_search_period s, and at once when a prediction finds nothing,
    # while a new UAV is being confirmed and when nothing is tracked.
    full_search_period: 0.1         # s (in stamps); 0 = search every frame set
