# The paper's appendix ablation scenes (A.0-A.3, B.0-B.3) on a flat floor with Site 1's
# parking spread: load_world_config("A.3") loads this file with scene: A.3. A.0 / B.0 are the
# geometry of A.1 / B.1 (the benchmark runs them without colour: SCENE_INFO[...]["use_color"]).
# Demo landmarks: sampling camera 0.6 m from the plane, 48 deg down; the path traces a
# circle 2 cm above the plane (drivers.sim.config.default_demo_landmarks).
version: 1
robot_id: sim
scene: A.1
parking_error:
  preset: site1
