"""ROS-free core: robot model, barriers, QP safety filter, estimators and simulation.

Nothing in this package imports rclpy or ROS message types (a test asserts it): nodes in
``cbf_safety.nodes`` translate messages to and from these numpy-level classes.
"""
