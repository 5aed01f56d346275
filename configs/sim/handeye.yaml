# The demo world (configs/sim/demo_world.yaml: every key not given here takes the same default)
# with a ChArUco calibration board lying on the workbench's table, for `mmpa calibrate hand-eye`
# and `mmpa bench hand-eye`. The robot, its TRUE hand-eye and its error budget are the demo
# world's, so a hand-eye calibrated here is the one the demo world's robot needs.
# Poses and points in the map frame, metres and degrees.
version: 1
robot_id: sim
scene: workbench

calibration_board:
  center: [0.80, -0.10, 0.503]  # middle of the printed chessboard: on the table (top z 0.50), 3 mm thick
  normal: [0.0, 0.0, 1.0]       # printed side up
  yaw_deg: 0.0                  # board x (its 7 columns) along map x
  squares_x: 7
  squares_y: 5
  square_m: 0.035
  marker_m: 0.026
  dictionary: DICT_5X5_100
  margin_m: 0.01                # white margin round the chessboard
  thickness_m: 0.003
  texels_per_square: 64         # 0.55 mm texels: about a pixel at 0.35 m
