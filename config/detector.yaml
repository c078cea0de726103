# Node detector: /<camera>/image_raw -> /<camera>/detections (u v area intensity, raw pixels,
# OpenCV convention: the centre of the top-left pixel is (0, 0)).
# The offline commands (detect, replay) read the same section.
detector:
  ros__parameters:
    # spot: IR marker spots on dark NIR frames (NIR landing paper 2.3);
    # vibe: ViBe background subtraction for unmarked UAVs against the sky (fisheye
    # anti-UAV paper 3.2, 4.2). Visible-light / fisheye scenarios want vibe.
    method: "spot"

    # The node's own settings (beside the detector's): ROI mode from the tracker.
    roi_from_tracks: true           # search around the tracks' reprojections when there are tracks
    prediction_max_age: 0.5         # s; older /uav/tracks are ignored (full-frame search)
    roi_margin: 0.0                 # px; keep predictions this far outside the image
    diagnostics_period: 1.0         # s, period of /diagnostics

    spot:
      # Foreground threshold. 0 = adaptive: local background + threshold_sigma * noise
      # sigma, both estimated on a sparse sample of each frame; > 0: a fixed level, DN.
      threshold: 0.0
      threshold_sigma: 4.0          # k of the adaptive threshold, noise sigmas
      # A candidate's brightest pixel must stand this many sigmas above the background
      # under it: sets the false-alarm rate (6: < 0.01 false spots per 4-Mpx noise frame).
      peak_sigma: 6.0
      background_tile: 256          # px, tiles of the local background level
      background_step: 32           # px, sampling step of the background / noise estimate
      min_noise: 0.5                # DN, floor of the noise sigma (dark frames that read 0)
      # Clustering (eq. 4): foreground pixels closer than J px are one candidate.
      cluster_window: 3.0           # J, px
      # Clean-up and shape limits on a candidate's foreground pixels.
      min_area: 2                   # px; 1 would keep isolated hot pixels
      max_area: 5000                # px; larger is a glint or the sun
      max_elongation: 6.0           # principal-axis ratio; larger is smear or a line
      # Sub-pixel centre: gaussian (iterated Gaussian-weighted centroid matched to the
      # spot width; reaches the Cramer-Rao bound), threshold (the paper's bilinear
      # interpolation + T0-thresholded centroid, eqs. 1-3), moment (binary blob).
      centroid: "gaussian"
      window: 8                     # T1 of eq. 3: half-size of the centroid window, px
      centroid_threshold_sigma: 2.0 # T0 of eq. 3 (centroid: threshold), noise sigmas
      upsample: 4                   # bilinear interpolation factor of eq. 1 (centroid: threshold)
      psf_sigma: 0.0                # px, Gaussian weight width; 0 = estimated per spot
      max_spots: 64                 # brightest spots reported per frame
      # ROI mode (the detector node's roi_from_tracks): search only around the tracks'
      # predicted pixels, the full frame every full_frame_interval frames and whenever a
      # predicted target is not found.
      roi_radius: 12                # px, half-size of the search square
      full_frame_interval: 30       # frames

    vibe:
      # ViBe (Barnich & Van Droogenbroeck 2011): N samples per pixel, background when
      # #min of them lie within R; conservative random update with probability 1/phi,
      # spatial propagation to a random neighbour.
      samples: 20                   # N
      radius: 20                    # R, grey levels (mono16 frames use their top 8 bits)
      min_matches: 2                # #min
      subsampling: 16               # phi
      seed: 0                       # random generator seed: runs repeat exactly
      # Morphology (paper 4.2): closing joins propeller pieces; opening removes speckle.
      close_size: 3                 # px, elliptic kernel; 0 or 1 = off
      open_size: 0                  # px; 0 or 1 = off
      # Regional merging: foreground pixels closer than this are one UAV.
      merge_distance: 8.0           # px
      min_area: 6                   # px of foreground in a target
      min_piece_area: 4             # px; a target needs one solid 8-connected piece
      max_area: 50000               # px; larger is cloud, not a UAV
      max_blobs: 64                 # largest targets reported per frame
      # Ghosts (the model still holding a UAV that has left, e.g. one in the first frame)
      # and drifting cloud edges look like their surroundings in the current frame: a
      # piece whose mean is within ghost_contrast grey levels of its surroundings' median,
      # or of ghost_fraction of the surrounding pixels, is dropped and the model
      # re-initialised there. ghost_contrast 0 = no ghost test.
      ghost_contrast: 10.0          # grey levels
      ghost_fraction: 0.5           # of the surrounding pixels
      ghost_margin: 4               # px, width of the surroundings ring
      # dark: only foreground darker than the background model (UAV silhouettes against
      # the sky); bright; or both.
      polarity: "dark"
      # Sudden global illumination change (a cloud over the sun): a jump of the frame's
      # median brightness by more than this fraction rescales the model; if more than
      # reinit_fraction of the frame is still foreground the model is re-initialised.
      illumination_ratio: 0.12
      reinit_fraction: 0.3
