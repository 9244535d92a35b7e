"""The paper's Section VII experiment, offline: the rig, its parameter file, bags and replays.

- :mod:`.closed_loop`: the rig (tracker → predictor → supervisor and filter → delayed robot)
  stepped on a recorded obstacle track, and its summary;
- :mod:`.parameters`: the pipeline's parameter table (the nodes declare the same table);
- :mod:`.bag_io`, :mod:`.bag_repair`: obstacle recordings in, result bags out;
- :mod:`.replay`, :mod:`.sweep`, :mod:`.plots`: ``cbf_safety replay`` and ``sweep``;
- :mod:`.paths`: the bundled bags and new result folders.

Nothing here imports rclpy: it runs the :mod:`cbf_safety.core` classes, as the nodes do.
"""
