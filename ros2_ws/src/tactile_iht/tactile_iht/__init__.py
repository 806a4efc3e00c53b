"""ROS-free core of the tactile in-hand translation system (importable without rclpy)."""
__version__ = "0.1.0"
