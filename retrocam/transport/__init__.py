"""Publishing results and serving control over Zenoh, and ROS 2 message encoding."""
