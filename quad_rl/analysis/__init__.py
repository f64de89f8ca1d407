"""Analysis, ROS-free: reports from bags (report), figures (plots) and the statistics the
studies share (stats)."""
