"""The ROS 2 shell: the interface, the nodes, and the processes that run them.

- :mod:`.interface`: topic names, message types, QoS (and the parameter table);
- :mod:`.node_parameters`, :mod:`.conversions`, :mod:`.robot_description`,
  :mod:`.spinning`: what every node shares;
- :mod:`.nodes`: one module per node (the console scripts of ``ros2 run cbf_safety``);
- :mod:`.launcher`, :mod:`.live`: start node processes; ``cbf_safety demo`` and
  ``replay --realtime``.

Nodes only translate messages and parameters to and from :mod:`cbf_safety.core`.
"""
