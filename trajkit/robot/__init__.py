"""Robot bags: ROS1/ROS2 I/O, poses, LiDAR perception, tracking, camera fusion and track metrics."""
