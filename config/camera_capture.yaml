# Node camera_capture: cameras -> /<camera>/image_raw (mono8/mono16) + /<camera>/camera_info.
# `cameras` and `calib_dir` come from pipeline.yaml (/**). One node may capture several
# cameras (each in its own thread) or one (launch: capture_per_camera:=true).
camera_capture:
  ros__parameters:
    # One source per camera, in the order of `cameras`; a single "sim" serves all of them.
    #   /dev/video0 or v4l2:0        V4L2 device through OpenCV (settings below)
    #   video:/path/file.mkv          a video file at its own frame rate
    #   images:/path/folder           an image folder (file names as stamps, or folder_fps)
    #   sim or sim:/path/scenario.yaml   the simulator (default: config/scenarios/demo.yaml)
    sources: ["sim"]
    # V4L2 settings, set on open and read back (mismatches are reported on /diagnostics).
    pixel_format: "GREY"            # GREY (mono8), Y16 (mono16), YUYV (luma kept), MJPG
    width: 0                        # px; 0 = the calibrated image width
    height: 0                       # px; 0 = the calibrated image height
    fps: 30.0                       # Hz
    exposure: 0.0                   # s; 0 = automatic exposure
    gain: -1.0                      # driver units; -1 = leave the driver's value
    # Frames are stamped with the driver's buffer time when it is plausible, otherwise
    # with the time they arrive; this shifts every stamp to mid-exposure (run time).
    stamp_offset: 0.0               # s: -exposure/2 for start-of-frame (end-of-exposure) driver stamps, +exposure/2 for start-of-exposure ones
    # Files and simulator.
    rate: 1.0                       # playback speed; 0 = as fast as possible
    loop: false                     # restart video files and image folders at their end
    folder_fps: 30.0                # Hz of image folders whose file names are not stamps
    publish_compressed: false       # also /<camera>/image_raw/compressed (PNG), for recording
    reopen:                         # a camera that fails is reopened, the others carry on
      initial_delay: 0.5            # s before the first reopen; doubles after each failure
      max_delay: 10.0               # s ceiling of the back-off
      stall_timeout: 2.0            # s without a frame -> reported stalled (ERROR)
    diagnostics_period: 1.0         # s
