"""Robot data in and out: ROS bags (rosbags, no ROS install) and a live robot over rosbridge."""
