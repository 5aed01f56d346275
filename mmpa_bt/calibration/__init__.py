"""Hand-eye calibration of the wrist camera against a ChArUco board (pure: OpenCV, numpy, scipy).

- ``board``: the board's specification (squares, sizes, dictionary) and OpenCV's board object;
- ``detect``: ChArUco corners and the board pose in one colour image (``T_camera_board``);
- ``solve``: ``cv2.calibrateHandEye`` with several methods and the joint refinement of the
  reprojection error over ``T_tcp_camera`` and ``T_base_board`` with its covariance;
- ``checks``: pose diversity, outliers, named warnings;
- ``views``: the poses to visit around a board (camera on a cone of directions);
- ``result``: ``hand_eye.json`` (what ``mmpa calibrate hand-eye`` writes).
"""
