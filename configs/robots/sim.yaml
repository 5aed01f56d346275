# Robot config of the simulated mobile manipulator (the embedded default of `mmpa run`).
# Units: metres, degrees for human-facing 6-vectors [x, y, z, roll, pitch, yaw], radians for joints.
robot_id: sim
kind: sim                      # sim: start the simulated drivers in-process over loopback zenoh
arm_model: ur5e
# Hand-eye: the wrist camera's optical frame in the TCP (flange) frame, [x,y,z,roll,pitch,yaw].
T_tcp_camera_xyzrpy: [0.0, 0.07, 0.03, 0.0, 0.0, 0.0]
# Arm-base mount on the mobile base, [x,y,z,roll,pitch,yaw]; used by scripted teaching only.
T_mobile_base_xyzrpy: [0.10, 0.0, 0.55, 0.0, 0.0, 0.0]
# Named joint poses (radians) that tree nodes such as `move_named` refer to.
named_poses:
  stow: [0.0, -1.9, 2.2, -1.87, -1.5708, 0.0]   # the sim arm starts here
  home: [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
# Request/reply deadline for each driver call (seconds).
request_timeout_s: 5.0
sim:
  world: ../sim/demo_world.yaml  # relative to this file
