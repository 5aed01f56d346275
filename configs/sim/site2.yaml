# Site 2 of the paper (quality inspection centre, flat floor): load_world_config("site2").
# Demo landmarks: the waste container's drain valve (drivers.sim.config.default_demo_landmarks).
version: 1
robot_id: sim
scene: site2
parking_error:
  preset: site2
