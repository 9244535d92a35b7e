"""A recording probe that runs as its own process, e.g. on another host (a network namespace).

``python host_probe.py OUT TOPIC=TYPE[@best_effort] ...`` subscribes to each topic (serialized
messages, as they arrive: reliable and deep by default, best effort where asked, for a
sensor stream) and appends one line per message to OUT: the monotonic receive time (s; the
clock is the machine's, the same in every network namespace), the topic and the CDR bytes
in hex, flushed at once. It ends on SIGINT or SIGTERM. :class:`ProbeFile` reads OUT back
into (time, message) lists as :class:`support.node_harness.RosProbe` records them.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Callable

if __name__ == '__main__':
    sys.path[:0] = [str(Path(__file__).resolve().parents[k]) for k in (2, 1)]

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                  reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def _message_class(name: str) -> Any:
    from cbf_safety.ros.conversions import message_class
    return message_class(name)


class ProbeFile:
    """What a :mod:`host_probe` process wrote so far: ``received[topic]`` as (time, message)."""

    def __init__(self, path: Path, types: dict[str, str]) -> None:
        from rclpy.serialization import deserialize_message
        self._deserialize = deserialize_message
        self.path = Path(path)
        self.types = {topic: _message_class(name) for topic, name in types.items()}
        self.received: dict[str, list[tuple[float, Any]]] = {t: [] for t in types}
        self._offset = 0

    def update(self) -> None:
        """Read the lines written since the last call (a partial last line waits)."""
        if not self.path.exists():
            return
        with open(self.path, 'rb') as file:
            file.seek(self._offset)
            data = file.read()
        end = data.rfind(b'\n') + 1
        self._offset += end
        for line in data[:end].splitlines():
            t, topic, payload = line.split(b' ')
            name = topic.decode()
            self.received[name].append(
                (float(t), self._deserialize(bytes.fromhex(payload.decode()), self.types[name])))


def main(argv: list[str]) -> int:
    """Record until SIGINT/SIGTERM; see the module's docstring."""
    from support.standalone import run_node

    out, specs = Path(argv[0]), argv[1:]

    def setup(node: Any) -> Any:
        file = open(out, 'w', encoding='ascii')

        def writer(topic: str) -> Callable[[bytes], None]:
            def write(data: bytes) -> None:
                file.write(f'{time.monotonic():.6f} {topic} {data.hex()}\n')
                file.flush()
            return write
        for spec in specs:
            topic, _, kind = spec.partition('=')
            name, _, mode = kind.partition('@')
            qos = qos_profile_sensor_data if mode == 'best_effort' else DEEP
            node.create_subscription(_message_class(name), topic, writer(topic), qos, raw=True)
        return file
    return run_node('host_probe', setup)


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
