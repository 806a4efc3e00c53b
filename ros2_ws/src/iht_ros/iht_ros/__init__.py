"""ROS glue shared by the project's nodes (rclpy): ``iht_ros.rosutil``. The core library,
tactile_iht, stays importable without ROS."""
