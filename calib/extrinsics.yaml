# Example rig: the NIR landing array of Yang et al. (2016) doubled to four cameras.
# Runway along +y (north), touchdown at the origin, UAVs approach from the south; the
# cameras stand either side of the runway (20 m and 25 m baselines) and look back along
# the glide path at a point 400 m out and 28 m up. position: optical centre in map (ENU),
# m; orientation: [qx, qy, qz, qw] of <camera>_optical (z forward, x right, y down) in map.
frame_id: map
cameras:
  cam0:
    position: [-10.02, 0.0, 1.48]
    orientation: [-0.008556631, 0.683271345, -0.730057167, 0.009142532]
  cam1:
    position: [10.01, 0.03, 1.52]
    orientation: [-0.008547932, -0.683309579, 0.730021612, 0.009132281]
  cam2:
    position: [-12.47, 60.11, 1.61]
    orientation: [-0.009301235, 0.686507896, -0.726996133, 0.009849794]
  cam3:
    position: [12.53, 59.96, 1.57]
    orientation: [-0.009348489, -0.686469055, 0.727031509, 0.009900878]
