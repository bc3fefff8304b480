"""ROS 2 input and output: Autoware tracks in ROS 2 bags and over rmw_zenoh, Lanelet2 maps,
``graphsim_msgs/msg/CrossingPredictions`` out (``docs/ros2.md``).

CDR, message definitions and type hashes need the ``ros2`` extra (``rosbags``); the modules import
it only where they use it, so the rest of the runtime works without it.
"""
