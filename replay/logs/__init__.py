"""Survey log readers (MCAP, ROS 1 bag, ROS 2 bag) producing typed sensor samples."""
