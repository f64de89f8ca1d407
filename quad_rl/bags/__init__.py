"""Bags of the loop topics: rosbag2 folders (metadata.yaml version 9 + MCAP, ros2msg schemas,
CDR) written from raw CDR bytes, with their episode index, repaired after a crash and read back.
ROS-free (rosbags and mcap only); the recorder node and the launcher that starts it are on the
ROS side.

topics: what a bag holds (the loop topics, their types, stamps and episode records);
index: the episode index; writer: writing a bag; repair: a bag whose writer died;
reader: reading a bag back."""
