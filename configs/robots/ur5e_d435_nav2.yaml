# Robot config of a real mobile manipulator: a UR5e arm (ur_rtde) with a RealSense D435 on
# the wrist, on a mobile base driven by ROS 2 Nav2 (reached over zenoh).
# Units: metres, seconds, radians for joints; degrees for human-facing 6-vectors
# [x, y, z, roll, pitch, yaw] (extrinsic xyz).
#
# Serve the drivers on the robot PC (each in its own process), then run tasks from there:
#   mmpa driver arm    --robot configs/robots/ur5e_d435_nav2.yaml
#   mmpa driver camera --robot configs/robots/ur5e_d435_nav2.yaml
#   mmpa driver base   --robot configs/robots/ur5e_d435_nav2.yaml
#   mmpa teach NAME    --robot configs/robots/ur5e_d435_nav2.yaml   (guided, by hand)
#   mmpa run TASK.yaml --robot configs/robots/ur5e_d435_nav2.yaml
robot_id: ur5e_mobile_1
kind: real
arm_model: ur5e                # nominal DH model for planning and the driver's envelope check

# Hand-eye: the D435 colour optical frame in the flange (tool0) frame, [x, y, z, roll, pitch, yaw].
# From a hand-eye calibration of this mount (camera 75 mm beside the flange axis, lens 45 mm
# in front of the flange face, optical axis along the tool z axis). Calibrate again after
# any remounting: IPE accuracy is bounded by this transform.
T_tcp_camera_xyzrpy: [0.0, -0.075, 0.045, 0.0, 0.0, 0.0]
# When it was measured (`mmpa calibrate hand-eye --update-config` writes the value above and a
# comment; `mmpa doctor` warns when it is older than max_age_days).
hand_eye:
  calibrated_at: null          # ISO 8601, e.g. 2026-12-01T09:30:00Z
  max_age_days: 180

# Arm-base mount on the mobile base (mobile frame = Nav2 base_link), [x, y, z, roll, pitch, yaw]:
# 0.25 m ahead of the base centre, on the 0.55 m deck, turned so that the arm's -x (its working
# side at q1 = 0) faces forward.
T_mobile_base_xyzrpy: [0.25, 0.0, 0.55, 0.0, 0.0, 180.0]

# Named joint poses (radians); each is inside ur.workspace (tests/test_ur_config.py checks it).
named_poses:
  stow: [0.0, -1.9, 2.2, -1.87, -1.5708, 0.0]       # folded over the deck, camera down: for driving
  home: [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
  look: [0.0, -1.2, 1.6, -1.97, -1.5708, 0.0]       # reaching forward, camera down at the bench

request_timeout_s: 5.0

bus:
  # Every process (drivers, runner, Nav2's zenoh bridge) connects to one zenoh router on the
  # robot PC at tcp/127.0.0.1:7447 (zenohd, or rmw_zenohd on the ROS 2 side); scouting off.
  config: ../zenoh/loopback-connect.json5
  # With drivers, runner or monitors on other hosts, use the secure profile instead (README,
  # "Deploying on a network"): `mmpa certs init /etc/mmpa/certs --robot ur5e_mobile_1`, then
  #   profile: secure
  #   certs: /etc/mmpa/certs
  #   router: tls/127.0.0.1:7447     # `mmpa router --robot THIS_FILE` serves it

# --- UR arm driver (drivers/ur, validated by drivers.ur.config.URConfig) --------------------
ur:
  host: 192.168.1.102          # the UR controller (remote control enabled on the pendant)
  # FK/IK from the arm's own factory calibration, read from the controller's primary interface
  # (port 30001) at start and cross-checked against getForwardKinematics (0.1 mm); `nominal` uses
  # the arm_model's DH instead.
  kinematics: controller
  payload_kg: 0.5              # the camera, its bracket and the tool, set on the controller at connect
  payload_cog_m: [0.0, -0.03, 0.04]
  frequency_hz: 500            # e-Series RTDE rate; also the servoJ streaming / monitoring rate
  freshness_s: 0.1             # the controller timestamp must advance within this, or nothing moves
  # The controller's RTDE watchdog, armed before every motion: when the driver sends nothing for
  # 1/this seconds (its process died or stalled), the controller stops the control script and the arm.
  watchdog_min_frequency_hz: 10
  # Box in the arm-base frame that every commanded flange position must stay in: in front of
  # (-x) and beside the arm, above the deck (z >= 0.05 m), never back over the mast (x <= 0.30).
  workspace:
    min_xyz_m: [-0.85, -0.55, 0.05]
    max_xyz_m: [0.30, 0.55, 0.95]
  # Caps checked before a motion is sent (a request above a cap is refused, not slowed down).
  # 1.6 rad/s admits the planner's speed_scale 0.5 on the UR5e limits (pi * 0.5 = 1.571 rad/s);
  # the controller's own safety configuration (pendant) stays the last line of defence.
  max_joint_speed_rad_s: 1.6
  max_joint_acc_rad_s2: 4.0
  max_tcp_speed_m_s: 0.25      # move_linear
  max_tcp_acc_m_s2: 1.0
  max_blend_m: 0.02
  recording_rate_hz: 20        # guided teaching: samples per second of the demonstrated path
  max_recording_s: 600
  start_tolerance_rad: 0.01    # first waypoint vs the current joints
  goal_tolerance_rad: 0.005    # a joint motion has succeeded within this of its last waypoint
  goal_tolerance_m: 0.002      # ... a linear motion within this of its last pose
  settle_timeout_s: 2.0
  servo_lookahead_s: 0.1       # servoJ smoothing (0.03 .. 0.2 s)
  servo_gain: 300              # servoJ proportional gain (100 .. 2000)
  stop_joint_acc_rad_s2: 2.0   # stopJ deceleration
  stop_tool_acc_m_s2: 10.0     # stopL / servoStop deceleration

# --- RealSense D435 (drivers/realsense, drivers.realsense.config.RealSenseConfig) -----------
realsense:
  serial: "135122071234"       # the D435 on this wrist (rs-enumerate-devices)
  width: 1280                  # colour stream; depth is aligned to colour
  height: 720
  fps: 30
  depth_width: 848             # D435 depth at its best-accuracy resolution
  depth_height: 480
  color_exposure_us: auto
  depth_exposure_us: auto
  frames_per_capture: 5        # lets the temporal filter settle; the last frame is returned
  depth_min_m: 0.15
  depth_max_m: 2.0
  filters:
    spatial: {enabled: true, magnitude: 2, smooth_alpha: 0.5, smooth_delta: 20}
    temporal: {enabled: true, smooth_alpha: 0.4, smooth_delta: 20, persistence: 3}

# --- Nav2 base (drivers/nav2, drivers.nav2.config.Nav2Config) -------------------------------
nav2:
  flavour: ros2dds             # Nav2 reached through zenoh-bridge-ros2dds (or rmw_zenoh)
  distro: jazzy
  namespace: ""                # e.g. robot1 for /robot1/navigate_to_pose
  action_name: navigate_to_pose
  pose_source: tf              # map -> odom -> base_link, published continuously (amcl_pose only after motion)
  pose_topic: amcl_pose
  frame_id: map
  base_frame: base_link
  pose_max_age_s: 2.0          # refuse a localisation older than this
  goal_timeout_s: 600
