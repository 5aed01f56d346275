# Site 1 of the paper (plant extract workshop, flat floor): load_world_config("site1").
# Every key not given takes the default of drivers/sim/config.py (= demo_world.yaml's values),
# demo landmarks included (the valve of the front container).
version: 1
robot_id: sim
scene: site1
parking_error:
  preset: site1      # the paper's "Initial Parking Pose Accuracy", Site 1
