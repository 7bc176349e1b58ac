# ROS camera_info of the pipe demo's camera (config/pipe-demo.toml): 320x240 grayscale, 90 deg
# horizontal field of view (f = 160 px), principal point in the image centre, no distortion.
image_width: 320
image_height: 240
camera_name: emtrack_pipe_demo
camera_matrix:
  rows: 3
  cols: 3
  data: [160.0, 0.0, 159.5, 0.0, 160.0, 119.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [160.0, 0.0, 159.5, 0.0, 0.0, 160.0, 119.5, 0.0, 0.0, 0.0, 1.0, 0.0]
