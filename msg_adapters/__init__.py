"""ROS 2 messages to and from numpy arrays, each checked for length and finiteness."""
