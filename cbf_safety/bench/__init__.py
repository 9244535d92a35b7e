"""``cbf_safety bench``: the filter's speed, offline (:mod:`.offline`) and live (:mod:`.live`).

:mod:`.report` runs the parts and prints the table; :mod:`.timing_probe` is the live part's
rclpy subscriber. The bench sits on top of the experiment and ROS layers and is imported by
the CLI only.
"""
