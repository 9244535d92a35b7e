"""The ROS interface module is the truth: the nodes use it as it says, and the document too.

``cbf_safety.ros.interface.TOPICS`` lists every topic with its type, QoS and nodes. The
nodes' ``create_publisher``/``create_subscription`` calls are read from their source (no
DDS needed) and compared with it, and docs/INTERFACES.md's node table with both.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from cbf_safety.ros import interface

ROOT = Path(__file__).resolve().parents[2]
NODES = ROOT / 'cbf_safety' / 'ros' / 'nodes'
DOC = (ROOT / 'docs' / 'INTERFACES.md').read_text()
BY_PARAMETER = {t.parameter: t.name for t in interface.TOPICS if t.parameter}


def _short(msgtype: str) -> str:
    package, _, name = msgtype.partition('/msg/')
    return f'{package}/{name}'


def declared() -> set[tuple[str, str, str, str, str]]:
    """(node, 'pub' | 'sub', topic, message class, QoS) of every entry of TOPICS."""
    rows = set()
    for topic in interface.TOPICS:
        cls = topic.msgtype.rpartition('/')[2]
        rows |= {(n, 'pub', topic.name, cls, topic.qos) for n in topic.publishers}
        rows |= {(n, 'sub', topic.name, cls, topic.qos) for n in topic.subscribers}
    return rows


def used() -> set[tuple[str, str, str, str, str]]:
    """The same tuples read from the nodes' calls that name a topic of the interface."""
    rows = set()
    for path in sorted(NODES.glob('*.py')):
        for call in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute)
                    and call.func.attr in ('create_publisher', 'create_subscription')):
                continue
            args = call.args
            topic = args[1]
            if (isinstance(topic, ast.Subscript) and isinstance(topic.slice, ast.Constant)
                    and topic.slice.value in BY_PARAMETER):
                name = BY_PARAMETER[topic.slice.value]  # named by a parameter: its default
            elif (isinstance(topic, ast.Attribute) and isinstance(topic.value, ast.Name)
                    and topic.value.id == 'interface'):
                name = getattr(interface, topic.attr)
            else:
                continue  # a topic from a parameter the table does not list (mocap, bags)
            qos = args[-1].id if isinstance(args[-1], ast.Name) else ast.unparse(args[-1])
            kind = 'pub' if call.func.attr == 'create_publisher' else 'sub'
            rows.add((path.stem, kind, name, args[0].id, qos))
    return rows


def test_the_nodes_use_the_topics_as_the_interface_declares_them() -> None:
    assert used() == declared()


def test_every_topic_constant_is_in_the_table() -> None:
    names = {getattr(interface, n) for n in dir(interface) if n.isupper()
             and isinstance(getattr(interface, n), str) and n not in ('WORLD_FRAME',)}
    assert names == {t.name for t in interface.TOPICS}


def test_the_document_lists_every_topic_at_its_nodes() -> None:
    table = {}
    section = DOC[DOC.index('## Nodes and topics'):DOC.index('### Quality of service')]
    for line in section.splitlines():
        m = re.match(r'\| `(\w+)` \| (.*) \| (.*) \|$', line)
        if m:
            table[m.group(1)] = (m.group(2), m.group(3))
    for topic in interface.TOPICS:
        shown = '/' + topic.name.lstrip('/')
        for node in topic.publishers:
            assert f'`{shown}`' in table[node][1], (node, shown)
        for node in topic.subscribers:
            assert f'`{shown}`' in table[node][0], (node, shown)
        assert _short(topic.msgtype) in DOC, topic.msgtype


def test_only_the_two_system_topics_are_absolute() -> None:
    absolute = {t.name for t in interface.TOPICS if t.name.startswith('/')}
    assert absolute == {'/diagnostics', '/clock'}


def test_a_topic_named_by_a_parameter_is_that_parameters_default() -> None:
    for topic in interface.TOPICS:
        if topic.parameter:
            for node in topic.publishers + topic.subscribers:
                specs = {s.name: s for s in interface.specs_for(node)}
                assert specs[topic.parameter].default == topic.name, (node, topic.parameter)
