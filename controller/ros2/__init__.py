"""A run in the ROS 2 tool chain: its run log as ROS 2 messages in MCAP, without ROS 2."""
