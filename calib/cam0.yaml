image_width: 2048
image_height: 2048
camera_name: cam0
camera_matrix:
  rows: 3
  cols: 3
  data: [6358.41, 0.0, 1027.36, 0.0, 6359.87, 1019.82, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.0412, 0.2137, 0.00013, -0.00021, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [6358.41, 0.0, 1027.36, 0.0, 0.0, 6359.87, 1019.82, 0.0, 0.0, 0.0, 1.0, 0.0]
