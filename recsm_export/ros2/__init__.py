"""recsm-ros2: the runtime as a live ROS 2 node on rclpy (the robot's sourced ROS 2, or the PyPI Jazzy wheels).

The node is recsm-run's stream on a ROS graph: a subscription pair is one more StereoSource (subscription.py,
stamps paired by stream/stamp_pairing.py), recsm-run's reader keeps the newest pair while one is in inference,
the StreamRunner steps it, and the publishers are one more Sink (publishers.py, messages from stream/ros_messages.py,
as recsm-run --out-bag writes them). Made of: the settings (options.py) as ROS parameters (parameters.py), the
stream's continuity (continuity.py: when the state resets), the status line (status.py) and the node's loop (node.py).

Nothing here imports torch; rclpy and the message packages are imported only by the modules that need them.
"""
