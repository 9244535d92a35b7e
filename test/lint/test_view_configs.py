"""The RViz2 config and the Foxglove layout show topics the pipeline publishes, as it does.

Neither tool runs here; what can drift is checked: every topic they subscribe to is one of
:data:`cbf_safety.ros.interface.TOPICS` (resolved in the root namespace), with the QoS it is
published with, the plots' indices and labels are the experiment's control points and
joints, and every panel the Foxglove layout places is configured.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Iterator

import yaml

from cbf_safety.experiment.closed_loop import DEFAULT_CONTROL_POINTS, ExperimentConfig
from cbf_safety.ros import interface

ROOT = Path(__file__).resolve().parents[2]
RVIZ = ROOT / 'config' / 'rviz' / 'experiment.rviz'
FOXGLOVE = ROOT / 'config' / 'foxglove' / 'experiment_layout.json'
TOPICS = {'/' + t.name.lstrip('/'): t for t in interface.TOPICS}
QOS = {'STATE_QOS': ('Reliable', 'Volatile'), 'LATCHED_QOS': ('Reliable', 'Transient Local'),
       'CLOCK_QOS': ('Reliable', 'Volatile')}


def _displays(node: Any) -> Iterator[dict]:
    if isinstance(node, dict):
        if 'Class' in node:
            yield node
        for value in node.values():
            yield from _displays(value)
    elif isinstance(node, list):
        for value in node:
            yield from _displays(value)


def test_rviz_shows_the_pipelines_topics_with_their_qos() -> None:
    config = yaml.safe_load(RVIZ.read_text())
    assert config['Visualization Manager']['Global Options']['Fixed Frame'] == \
        interface.WORLD_FRAME
    seen = set()
    for display in _displays(config):
        for key in ('Topic', 'Description Topic'):
            if key in display:
                topic = display[key]
                spec = TOPICS[topic['Value']]
                assert (topic['Reliability Policy'], topic['Durability Policy']) == \
                    QOS[spec.qos], topic['Value']
                seen.add(topic['Value'])
    assert seen == {'/robot_description', '/safety_filter/markers'}


def test_foxglove_layout_plots_what_the_pipeline_publishes() -> None:
    layout = json.loads(FOXGLOVE.read_text())
    placed = set(re.findall(r'"([\w ]+![\w]+)"', json.dumps(layout['layout'])))
    assert placed == set(layout['configById'])
    paths = [p for cfg in layout['configById'].values() for p in cfg.get('paths', [])]
    points = [name for name, _ in DEFAULT_CONTROL_POINTS]
    joints = list(ExperimentConfig().robot().joint_names)
    for path in paths:
        topic, field, index = re.fullmatch(r'(/[\w/]+)\.(\w+)\[(\d+)\]', path['value']).groups()
        assert topic in TOPICS, topic
        names = points if topic == '/safety_filter/barrier' else joints
        assert path['label'] == names[int(index)], path
    assert {p['value'] for p in paths if p['value'].startswith('/safety_filter/barrier')} == {
        f'/safety_filter/barrier.data[{i}]' for i in range(len(points))}
    for cfg in layout['configById'].values():
        for key in ('topicToRender', 'topicPath'):
            if key in cfg:
                assert cfg[key] in TOPICS, cfg[key]
        for topic in cfg.get('topics', {}):
            assert topic in TOPICS, topic
