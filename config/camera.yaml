# ROS camera_info of emtrack's simulated camera: 640x480 grayscale, 90 deg horizontal field of
# view (f = 320 px), principal point in the image centre, no distortion. Replace with the output
# of `ros2 run camera_calibration cameracalibrator` for a real camera; the keys are the same.
image_width: 640
image_height: 480
camera_name: emtrack_sim
camera_matrix:
  rows: 3
  cols: 3
  data: [320.0, 0.0, 319.5, 0.0, 320.0, 239.5, 0.0, 0.0, 1.0]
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
  data: [320.0, 0.0, 319.5, 0.0, 0.0, 320.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
