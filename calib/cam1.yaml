image_width: 2048
image_height: 2048
camera_name: cam1
camera_matrix:
  rows: 3
  cols: 3
  data: [6371.95, 0.0, 1020.71, 0.0, 6370.62, 1025.44, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.0388, 0.1861, -9.0e-05, 0.00017, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [6371.95, 0.0, 1020.71, 0.0, 0.0, 6370.62, 1025.44, 0.0, 0.0, 0.0, 1.0, 0.0]
