"""The launch file names only what exists (``launch/edgefbg.launch.xml``; docs/design.md §3).

``ros2 launch`` is not installable here (no ``launch``/``launch_ros`` wheels), so the file is
checked as data: every ``$(var X)`` is a declared argument, every executable is a console script
of this package (or tf2_ros's static transform publisher), every parameter set is a field of
that node's configuration, every package file it names exists and is installed by setup.py,
and the switches are booleans. A real bring-up on a ROS 2 Jazzy install is documented in
README.md as not run here.
"""

import dataclasses
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from edgefbg_ros.data.bag.record import RecorderConfig
from edgefbg_ros.viewer.marker_geometry import MarkersConfig
from edgefbg_ros.viewer.viewer_config import ViewerConfig

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / 'launch' / 'edgefbg.launch.xml'
ROOT = ET.parse(LAUNCH).getroot()
ARGS = {a.get('name'): a.get('default') for a in ROOT.iter('arg')}
SHARE = '$(find-pkg-share edgefbg_ros)/'


def _config_fields(exe: str) -> set[str]:
    if exe in ('driver', 'infer'):
        pytest.importorskip('rclpy')
        from edgefbg_ros.nodes import driver, infer  # noqa: F401 (the ROS nodes' configs)
        cls = {'driver': driver.DriverConfig, 'infer': infer.InferConfig}[exe]
    else:
        cls = {'viewer': ViewerConfig, 'recorder': RecorderConfig, 'markers': MarkersConfig}[exe]
    return {f.name for f in dataclasses.fields(cls)}


def _console_scripts() -> set[str]:
    setup = (REPO / 'setup.py').read_text()
    return set(re.findall(r"'(\w+) = edgefbg_ros\.[\w.]+:main'", setup))


def test_every_substitution_names_a_declared_argument():
    text = LAUNCH.read_text()
    used = set(re.findall(r'\$\(var (\w+)\)', text))
    assert used <= set(ARGS), sorted(used - set(ARGS))
    assert set(ARGS) <= used, f'declared but unused: {sorted(set(ARGS) - used)}'
    assert all(a.get('description') for a in ROOT.iter('arg'))


def test_every_executable_exists():
    scripts = _console_scripts()
    nodes = [(n.get('pkg'), n.get('exec')) for n in ROOT.iter('node')]
    assert {('edgefbg_ros', e) for e in ('driver', 'infer', 'markers')} <= set(nodes)
    for pkg, exe in nodes:
        assert (pkg == 'edgefbg_ros' and exe in scripts) or \
            (pkg, exe) == ('tf2_ros', 'static_transform_publisher'), (pkg, exe)


def test_every_parameter_is_a_field_of_its_node():
    for node in ROOT.iter('node'):
        if node.get('pkg') != 'edgefbg_ros':
            continue
        names = {p.get('name') for p in node.iter('param') if p.get('name')}
        assert names <= _config_fields(node.get('exec')), (node.get('exec'), names)
        files = [p.get('from') for p in node.iter('param') if p.get('from')]
        assert len(files) == 1, node.get('exec')


def test_every_package_file_exists_and_is_installed():
    setup = (REPO / 'setup.py').read_text()
    named = [v[len(SHARE):] for v in ARGS.values() if v and v.startswith(SHARE)]
    assert named, 'the parameter files come from the package share directory'
    for rel in named:
        assert (REPO / rel).is_file(), rel
        assert f"glob('{Path(rel).parent}/*{Path(rel).suffix}')" in setup, rel
    assert "glob('launch/*.launch.xml')" in setup


def test_switches_are_booleans_and_the_transform_ties_the_base_to_the_robot():
    for node in ROOT.iter('node'):
        cond = node.get('if')
        if cond:
            arg = re.fullmatch(r'\$\(var (\w+)\)', cond).group(1)
            assert ARGS[arg] in ('true', 'false'), arg
    switched = {n.get('exec'): n.get('if') for n in ROOT.iter('node')}
    assert switched['markers'] == '$(var markers)' and ARGS['markers'] == 'true'
    tf = next(n for n in ROOT.iter('node') if n.get('exec') == 'static_transform_publisher')
    flags = dict(re.findall(r'(--[\w-]+) (\$\(var \w+\))', tf.get('args')))
    assert flags['--frame-id'] == '$(var parent_frame)'
    assert flags['--child-frame-id'] == '$(var frame_id)'
    assert {'--x', '--y', '--z', '--roll', '--pitch', '--yaw'} <= set(flags)
    for node in ROOT.iter('node'):
        assert node.get('namespace') == '$(var namespace)', node.get('exec')
