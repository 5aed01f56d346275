"""Intel RealSense D4xx wrist camera driver (pyrealsense2): ``RealSenseCamera``, ``RealSenseConfig``."""
