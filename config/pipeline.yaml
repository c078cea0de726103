# What every node of the pipeline shares (`/**` matches every node name).
# The launch file passes this file first to each node, then config/<node>.yaml, then
# its own arguments (calib_dir, cameras, use_sim_time), later entries winning.
#
# Note for edits: rcl cannot type an empty YAML list, so a list parameter is either
# given with at least one element or left out (the node's default applies).
/**:
  ros__parameters:
    # Cameras a node handles, by name in calib/extrinsics.yaml; left out = every
    # calibrated camera, so the file fits any calib/. The camera index in
    # /uav/observations is always the extrinsics.yaml order, whatever subset a node runs.
    # On a split over several computers, set it per computer (launch: cameras:=cam0,cam1):
    # cameras: ["cam0", "cam1"]
    # Calibration folder with <camera>.yaml and extrinsics.yaml; empty = the package's
    # share/uav_camera_array/calib (the launch file always sets it).
    calib_dir: ""
