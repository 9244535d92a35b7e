"""A mocap host whose clock is off: re-stamp the tracker's estimates by a skew, as they leave.

``python skew_relay.py SKEW_FILE`` runs on the mocap host beside ``obstacle_tracker``, whose
``/obstacle/state`` is remapped to ``unskewed/obstacle/state``: every estimate is published
on ``/obstacle/state`` with its header stamp moved by the skew (s) written in SKEW_FILE
(re-read at 20 Hz; 0 when absent), which is what a host whose clock runs ``skew`` ahead
sends: its player and tracker stamp with that clock, and agree with each other, so only the
control host, judging the stamps on its own clock, sees the skew (as age, or as the future).
Ends on SIGINT or SIGTERM.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

if __name__ == '__main__':
    sys.path[:0] = [str(Path(__file__).resolve().parents[k]) for k in (2, 1)]

UNSKEWED = 'unskewed/obstacle/state'
"""Where the tracker's estimates arrive (its ``obstacle/state``, remapped)."""


def main(argv: list[str]) -> int:
    """Relay with the skew of the file; see the module's docstring."""
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from cbf_safety.ros import interface
    from cbf_safety.ros.conversions import ns_to_stamp
    from support.standalone import run_node

    skew_file = Path(argv[0])
    skew_ns = [0]

    def read_skew() -> None:
        try:
            skew_ns[0] = round(float(skew_file.read_text()) * 1e9)
        except (OSError, ValueError):
            skew_ns[0] = 0

    def setup(node: Any) -> None:
        publisher = node.create_publisher(MultiDOFJointTrajectory, interface.OBSTACLE_STATE,
                                          interface.STATE_QOS)

        def relay(msg: MultiDOFJointTrajectory) -> None:
            stamp = msg.header.stamp
            msg.header.stamp = ns_to_stamp(stamp.sec * 1_000_000_000 + stamp.nanosec
                                           + skew_ns[0])
            publisher.publish(msg)

        node.create_subscription(MultiDOFJointTrajectory, UNSKEWED, relay, interface.STATE_QOS)
        node.create_timer(0.05, read_skew)
        read_skew()
    return run_node('skew_relay', setup)


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
