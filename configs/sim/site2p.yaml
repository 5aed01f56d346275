# Site 2' of the paper: Site 2 with a speed bump under the base: load_world_config("site2p").
# Only x, y and yaw of a parking are drawn (the paper's Site 2' spread); the base's z, roll
# and pitch follow from the bump under its wheels (drivers/sim/terrain.py), plus Site 2's
# flat-floor spread as residual. The base is taught standing on the bump too.
version: 1
robot_id: sim
scene: site2
terrain:
  speed_bump:            # triangular prism 1000 x 350 x 50 mm, ridge across the base's x axis
    center_xy: [0.30, 0.0]   # ridge 8 cm ahead of the front wheels (x = 0.22) at the taught pose
    yaw_deg: 90.0
    length_m: 1.0
    width_m: 0.35
    height_m: 0.05
parking_error:
  preset: site2p         # z_roll_pitch: terrain by default for this preset
# The operator places the camera higher than at Site 2 (0.9 m from the bench,
# 46 deg down): parked on the bump the base turns by up to ~30 deg, and a wider view keeps
# enough of the taught scene in the first capture.
demo:
  sampling_camera:
    position: [0.48, 0.0, 1.15]
    look_at: [1.10, 0.0, 0.50]
  valve:                 # Site 2's drain valve of the waste container (as the default)
    center: [0.80, -0.12, 0.66]
    axis: [-1.0, 0.0, 0.0]
    radius: 0.04
