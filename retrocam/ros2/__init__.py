"""ROS 2: the messages, TF and diagnostics retrocam publishes, and the transport that carries them."""
