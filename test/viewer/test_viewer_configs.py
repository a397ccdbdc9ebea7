"""The shipped RViz2 and Foxglove set-ups name the contract's topics, types and frame.

The ground truth is shown through ``/fbg/markers`` (the markers node), never as the PoseArray
``/mocap/markers``: RViz2 refuses a whole PoseArray for one NaN pose, and a lost marker is NaN.
"""

import json
import re
from pathlib import Path

import yaml

from edgefbg_ros.contract import (
    FRAME_ID,
    POINTS,
    TOPIC_MARKERS,
    TOPIC_MOCAP,
    TOPIC_PATH,
    TOPIC_SHAPE,
    TOPIC_TYPES,
    TYPE_MARKERS,
)
from edgefbg_ros.viewer.marker_geometry import (
    NS_SHAPE,
    NS_TIP,
    NS_TRUTH,
)

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RVIZ_CLASS_TYPE = {'rviz_default_plugins/PoseArray': 'geometry_msgs/msg/PoseArray',
                   'rviz_default_plugins/Path': 'nav_msgs/msg/Path',
                   'rviz_default_plugins/MarkerArray': TYPE_MARKERS}
SHOWN_TYPES = {**TOPIC_TYPES, TOPIC_MARKERS: TYPE_MARKERS}


def leaves(node):
    if isinstance(node, str):
        return [node]
    return leaves(node['first']) + leaves(node['second'])


def test_rviz_shows_shape_path_and_markers_in_the_base_frame():
    cfg = yaml.safe_load((CONFIG / 'edgefbg.rviz').read_text())['Visualization Manager']
    assert cfg['Global Options']['Fixed Frame'] == FRAME_ID
    shown = {}
    for d in cfg['Displays']:
        if 'Topic' in d:
            topic = d['Topic']['Value']
            assert RVIZ_CLASS_TYPE[d['Class']] == SHOWN_TYPES[topic], topic
            assert d['Topic']['Reliability Policy'] == 'Best Effort'
            shown[topic] = d['Class']
            if topic == TOPIC_MARKERS:
                assert d['Namespaces'] == {NS_SHAPE: True, NS_TRUTH: True, NS_TIP: True}
        if 'Reference Frame' in d:
            assert d['Reference Frame'] == FRAME_ID
    assert set(shown) == {TOPIC_SHAPE, TOPIC_PATH, TOPIC_MARKERS}
    assert shown[TOPIC_MARKERS] == 'rviz_default_plugins/MarkerArray'
    assert TOPIC_MOCAP not in shown                     # no PoseArray display of NaN markers
    grid = next(d for d in cfg['Displays'] if d['Class'] == 'rviz_default_plugins/Grid')
    assert grid['Cell Size'] == 0.05                    # m, like the page's 50 mm grid


def test_foxglove_layout_is_whole_and_names_the_contract():
    layout = json.loads((CONFIG / 'foxglove_layout.json').read_text())
    assert sorted(leaves(layout['layout'])) == sorted(layout['configById'])
    three_d = layout['configById']['3D!edgefbg']
    assert three_d['followTf'] == FRAME_ID
    # /mocap/markers stays for bags and the viewer's bridge, which have no /fbg/markers
    assert set(three_d['topics']) == {TOPIC_SHAPE, TOPIC_PATH, TOPIC_MOCAP, TOPIC_MARKERS}
    grid, = three_d['layers'].values()
    assert grid['layerId'] == 'foxglove.Grid' and grid['frameId'] == FRAME_ID
    assert grid['size'] / grid['divisions'] == 0.05
    paths = [p['value'] for p in layout['configById']['Plot!edgefbg-tip']['paths']]
    for path in paths:
        topic, index = re.fullmatch(r'(/[\w/]+)\.poses\[(\d+)\]\.position\.[xyz]', path).groups()
        assert topic in (TOPIC_SHAPE, TOPIC_MOCAP) and int(index) == POINTS - 1
    for cfg in layout["configById"].values():
        if 'topicToRender' in cfg:
            assert TOPIC_TYPES[cfg['topicToRender']] == 'diagnostic_msgs/msg/DiagnosticArray'
