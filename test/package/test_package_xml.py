"""package.xml declares what the package imports (issue 37, item 9).

``rosdep install`` and ``colcon test`` read package.xml only, so it must name every package the
nodes import, and nothing of the offline pipeline as a run-time dependency:

- **The runtime** is every module the node modules (``edgefbg_ros/nodes/``) reach through their
  module-level imports, read with ``ast`` (nothing is imported), plus the modules that a registry
  loads by name (a string naming a package module: the driver's backends) and the message
  packages of the topics' types in ``contract.py`` (the recorder and player load those classes
  by name). Each third-party package imported there (at module level or in a function) is an
  ``exec_depend``: ROS packages under their own name, Python ones under their rosdep key
  (``KEYS``); a package without a rosdep key (``NO_KEY``) is named in a package.xml comment and,
  unless optional, in setup.py's ``RUNTIME`` (``install_requires``).
- **No more**: every ``exec_depend`` is needed by the runtime or by ``launch/``.
- **The tests**: every third-party package imported by ``test/`` or by any module of the package
  (the tests cover the offline pipeline too), and the pytest plugins pytest.ini uses, is a
  ``test_depend`` or ``exec_depend`` (or a ``NO_KEY`` named in a comment).
"""

import ast
import functools
import re
import sys
import xml.etree.ElementTree as ET
from importlib.util import resolve_name
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PACKAGE = REPO / 'edgefbg_ros'
XML_TEXT = (REPO / 'package.xml').read_text('utf8')
XML = ET.fromstring(XML_TEXT)
EXEC = {e.text.strip() for tag in ('depend', 'exec_depend') for e in XML.iter(tag)}
TEST = EXEC | {e.text.strip() for e in XML.iter('test_depend')}
COMMENTS = ' '.join(re.findall(r'<!--(.*?)-->', XML_TEXT, re.S))

KEYS = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
    'aiohttp': 'python3-aiohttp', 'onnxruntime': 'python3-onnxruntime-pip',
    'matplotlib': 'python3-matplotlib', 'sklearn': 'python3-sklearn', 'tqdm': 'python3-tqdm',
    'sqlalchemy': 'python3-sqlalchemy', 'pytest': 'python3-pytest',
    'pytest_timeout': 'python3-pytest-timeout', 'hypothesis': 'python3-hypothesis',
}
"""Python module -> its rosdep key (ros/rosdistro rosdep/python.yaml)."""
NO_KEY = {
    'mcap': 'mcap', 'rosbags': 'rosbags', 'seabreeze': 'seabreeze', 'foxglove': 'foxglove-sdk',
    'torch': 'torch', 'optuna': 'optuna', 'onnx': 'onnx', 'mcap_ros2': 'mcap-ros2-support',
}
"""Python module -> its pip name, for packages rosdep has no key for (installed with pip)."""
PIP = {'numpy': 'numpy', 'scipy': 'scipy', 'yaml': 'pyyaml', 'aiohttp': 'aiohttp',
       'onnxruntime': 'onnxruntime', 'mcap': 'mcap', 'rosbags': 'rosbags'}
"""Python module -> the requirement in setup.py's RUNTIME."""
OPTIONAL = {'seabreeze': 'the seabreeze backend (extra [seabreeze])',
            'foxglove': "the viewer's Foxglove bridge (extra [foxglove])"}
"""Runtime packages a node imports only when asked to (a pip extra, not install_requires)."""
LAUNCH = {'ros2launch', 'launch_xml', 'launch_ros'}
"""What an XML launch file needs: the command, its XML front end and the ROS actions."""
STDLIB = set(sys.stdlib_module_names) | {'__future__'}


def _is_ros(module: str) -> bool:
    return module in {'rclpy', 'ament_index_python', 'tf2_ros'} or \
        module.endswith(('_msgs', '_srvs', '_interfaces'))


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


MODULES = {_module_name(p): p for p in PACKAGE.rglob('*.py')}


@functools.cache
def _read(path: Path) -> tuple[frozenset, frozenset, frozenset]:
    """(project modules imported outside functions, third-party top-level packages imported
    anywhere, string constants) of one file."""
    name = _module_name(path) if path.is_relative_to(PACKAGE) else ''
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    project, third, strings = set(), set(), set()

    def visit(node, in_function: bool) -> None:
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            strings.add(node.value)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = resolve_name('.' * node.level + (node.module or ''), package) \
                    if node.level else node.module
                targets = [base, *(f'{base}.{a.name}' for a in node.names)]
            for target in targets:
                parts = target.split('.')
                if parts[0] == 'edgefbg_ros':
                    if not in_function:
                        project.update(m for m in ('.'.join(parts[:i + 1])
                                                   for i in range(len(parts))) if m in MODULES)
                elif parts[0] not in STDLIB:
                    third.add(parts[0])
        inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(ast.parse(path.read_text('utf8')), False)
    return frozenset(project), frozenset(third), frozenset(strings)


@functools.cache
def _runtime() -> tuple[frozenset[str], frozenset[str]]:
    """(runtime modules, their third-party packages), walked from the node modules (once, when
    a test first asks: collecting the suite does not pay for the walk)."""
    todo = [m for m in MODULES if m.startswith('edgefbg_ros.nodes')]
    seen, third = set(), set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        project, imported, strings = _read(MODULES[name])
        third |= imported
        todo += [*project, *(s for s in strings if s in MODULES)]
    _, _, contract = _read(MODULES['edgefbg_ros.contract'])
    third |= {s.split('/')[0] for s in contract if re.fullmatch(r'\w+/(msg|srv)/\w+', s)}
    return frozenset(seen), frozenset(third)


def _key(module: str) -> str | None:
    return module if _is_ros(module) else KEYS.get(module)


def _unmapped(modules) -> list[str]:
    return sorted(m for m in modules if _key(m) is None and m not in NO_KEY)


def test_the_walk_reaches_the_runtime_and_stops_there():
    for name in ('edgefbg_ros.runtime.onnx_model', 'edgefbg_ros.drivers.sim',
                 'edgefbg_ros.data.bag.reader', 'edgefbg_ros.viewer.server'):
        assert name in _runtime()[0], name
    offline = sorted(m for m in _runtime()[0] if m.split('.')[1:2] in
                     (['learn'], ['tune'], ['calibrate'], ['cli'], ['evaluate'], ['baselines']))
    assert offline == []
    assert {'rclpy', 'onnxruntime', 'mcap', 'scipy', 'sensor_msgs'} <= _runtime()[1]
    assert not _runtime()[1] & {'torch', 'optuna', 'matplotlib', 'sklearn', 'tqdm', 'onnx'}


def test_every_runtime_import_is_an_exec_depend():
    assert _unmapped(_runtime()[1]) == [], 'add the rosdep key to KEYS or the pip name to ' \
        'NO_KEY, and declare it in package.xml'
    missing = sorted(_key(m) for m in _runtime()[1] if _key(m) and _key(m) not in EXEC)
    assert missing == [], f'package.xml lacks <exec_depend> for {missing}'
    unnamed = sorted(NO_KEY[m] for m in _runtime()[1] if m in NO_KEY
                     and NO_KEY[m] not in COMMENTS)
    assert unnamed == [], f'package.xml should say in a comment how {unnamed} are installed'


def test_no_exec_depend_beyond_the_runtime_and_the_launch_files():
    needed = {_key(m) for m in _runtime()[1]} | _launch_packages()
    extra = sorted(EXEC - needed)
    assert extra == [], f'package.xml <exec_depend> not used at run time: {extra}'


def _launch_packages() -> set[str]:
    files = sorted((REPO / 'launch').glob('*.launch.xml'))
    named = {e.get('pkg') for f in files for e in ET.parse(f).iter() if e.get('pkg')}
    return (named - {'edgefbg_ros'}) | (LAUNCH if files else set())


def test_the_launch_files_packages_are_exec_depends():
    missing = sorted(_launch_packages() - EXEC)
    assert missing == [], f'package.xml lacks <exec_depend> for {missing}'


def test_the_tests_dependencies_are_test_depends():
    local = {p.stem for p in (REPO / 'test').rglob('*.py')}
    imported = set()
    for path in [*(REPO / 'test').rglob('*.py'), *MODULES.values()]:
        imported |= _read(path)[1]
    imported -= local
    ini = (REPO / 'pytest.ini').read_text()
    if re.search(r'^timeout\s*=', ini, re.M):
        imported.add('pytest_timeout')
    assert {'pytest', 'hypothesis', 'torch'} <= imported
    assert _unmapped(imported) == [], 'add the rosdep key to KEYS or the pip name to NO_KEY'
    missing = sorted(_key(m) for m in imported if _key(m) and _key(m) not in TEST)
    assert missing == [], f'package.xml lacks <test_depend> for {missing}'
    unnamed = sorted(NO_KEY[m] for m in imported if m in NO_KEY and NO_KEY[m] not in COMMENTS)
    assert unnamed == [], f'package.xml should say in a comment how {unnamed} are installed'


def test_install_requires_is_the_runtime():
    """``pip install .`` brings what the nodes import and nothing of the offline pipeline."""
    tree = ast.parse((REPO / 'setup.py').read_text('utf8'))
    runtime = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                   and getattr(n.targets[0], 'id', '') == 'RUNTIME')
    names = {re.split(r'[<>=!~\[; ]', r, maxsplit=1)[0].lower() for r in runtime} - {'setuptools'}
    wanted = {PIP[m] for m in _runtime()[1] if not _is_ros(m) and m not in OPTIONAL}
    assert names == wanted
