"""UR arm driver through ur_rtde (DESIGN.md §8): :class:`drivers.ur.driver.URArm`.

``config`` validates the robot config's ``ur`` section, ``poses`` converts UR poses
``[x, y, z, rx, ry, rz]`` (the only place they exist, DESIGN.md §3), ``checks`` holds the
pure pre-motion checks (timing, caps, workspace envelope), ``primary`` reads the arm's
calibrated DH from the controller's primary interface (kinematics info) and ``calibration``
turns it into the driver's kinematics and checks it against the controller's forward
kinematics. ur_rtde is imported only when a real connection is made, so the fakes of the
tests need no controller.
"""
