image_width: 2048
image_height: 2048
camera_name: cam3
camera_matrix:
  rows: 3
  cols: 3
  data: [6361.12, 0.0, 1021.55, 0.0, 6362.77, 1028.06, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.0401, 0.1995, -0.00018, -5.0e-05, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [6361.12, 0.0, 1021.55, 0.0, 0.0, 6362.77, 1028.06, 0.0, 0.0, 0.0, 1.0, 0.0]
