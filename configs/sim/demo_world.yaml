# The demo world of the simulator (drivers/sim), laid out as in LAYOUT.md.
# Loaded by drivers.sim.config.load_world_config(); unknown keys are errors.
# Poses: [x, y, z, roll, pitch, yaw] in metres and degrees (extrinsic xyz), or a 4x4 matrix.
version: 1

# Key prefix on the bus: mmpa/<robot_id>/...
robot_id: sim

# Scene geometry (drivers/sim/scene.py). Only the workbench exists.
scene: workbench

# TRUE arm-base mounting on the mobile base (arm base z up, x forward).
T_mobile_base: [0.25, 0.0, 0.55, 0.0, 0.0, 0.0]

# TRUE hand-eye: camera optical frame in the TCP frame (optical z along tool z).
# A robot config may believe a different one (hand-eye calibration error).
T_tcp_camera: [0.0, 0.07, 0.03, 0.0, 0.0, 0.0]

# Where the mobile base stands when the world starts (= the taught parking pose).
T_map_mobile_start: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

# D435-like wrist camera, colour with registered depth.
camera:
  width: 640
  height: 480
  fx: 615.0
  fy: 615.0
  cx: 319.5            # pixel centres at integer coordinates (as mmpa_bt.rgbd.frame_points)
  cy: 239.5
  depth_min_m: 0.15    # readings outside [min, max] are 0 (no reading)
  depth_max_m: 4.0
  noise:
    depth_k_per_m: 0.0028   # depth RMS = k * z^2: 1.0 mm at 0.6 m, 2.5 mm at 0.95 m, 11 mm at 2 m
    color_sigma: 2.0        # additive Gaussian colour noise, uint8 levels
    grazing_cos_min: 0.1    # drop readings hit at more than ~84 deg from the surface normal

arm:
  model: ur5e
  initial_q: [0.0, -1.9, 2.2, -1.87, -1.5708, 0.0]   # rad; a stowed pose over the base
  max_joint_speed_rad_s: 3.14159265                  # per joint, between waypoints
  start_tolerance_rad: 0.001                         # first waypoint vs current joints when t[0] == 0

base:
  navigation_duration_s: 5.0   # simulated seconds per navigation

# Parking error per navigation: T_map_mobile = goal @ T_from_xyzrpy(error),
# error ~ N(mean, std) per axis [tx, ty, tz, roll, pitch, yaw] (m, deg).
# Default: the paper's Site 1 (Table "Initial Parking Pose Accuracy").
# Instead of mean/std you may write `preset: site1 | site2 | site2p` (Site 2' = speed bump).
parking_error:
  mean: [0.0011, -0.0995, -0.0012, 0.2151, -0.0036, 0.0023]
  std:  [0.0281,  0.0179,  0.0013, 0.1593,  0.1439, 2.9214]
  fixed_xy_yaw: null           # [x, y, yaw] (m, m, deg) parks exactly there instead of drawing

speedup: 10.0   # simulated seconds per wall second; 1.0 = real time
seed: 0         # seeds parking errors and sensor noise; null = fresh entropy

# Landmarks of the demo world (map frame), used by the teach script and tests.
demo:
  sampling_camera:             # camera pose at teaching: 30 deg down, optical x = -y(map)
    position: [0.50, 0.0, 0.95]
    look_at: [1.2794, 0.0, 0.50]   # 0.9 m along (cos30, 0, -sin30)
  valve:                       # handwheel of the container's valve, facing the robot
    center: [0.79, 0.15, 0.70]
    axis: [-1.0, 0.0, 0.0]
    radius: 0.05
