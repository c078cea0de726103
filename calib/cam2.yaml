image_width: 2048
image_height: 2048
camera_name: cam2
camera_matrix:
  rows: 3
  cols: 3
  data: [6366.3, 0.0, 1024.18, 0.0, 6367.04, 1022.93, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.0437, 0.2472, 6.0e-05, 4.0e-05, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [6366.3, 0.0, 1024.18, 0.0, 0.0, 6367.04, 1022.93, 0.0, 0.0, 0.0, 1.0, 0.0]
