"""The package's import structure (docs/design.md §7): one direction, no hidden lazy imports.

Reads every module of ``edgefbg_ros`` with ``ast`` (nothing is imported to find the edges):
module-level imports of the project's own modules must form no cycle, and no function may
import a project module (a lazy import is how a cycle hides). The command line's verb table
loads verb modules through ``importlib`` on purpose (a verb must not pay for another verb's
dependencies, e.g. torch), which is not an ``import`` statement and is not counted. The runtime
path (nodes, ONNX inference, bag I/O) must not pull in torch or the training code.

One function-level import is allowed, for a stated reason (`ALLOWED_LAZY`).
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGE = REPO / 'edgefbg_ros'


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts = parts[:-1]
    return '.'.join(parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob('*.py'))}
ALLOWED_LAZY = {
    ('edgefbg_ros/evaluate/predictors.py', 'edgefbg_ros.learn.run_predictor'):
        'a training-run directory needs torch; scoring an ONNX model or a baseline must work '
        'where the train extra (torch) is not installed',
}


def _resolve(module: str, node: ast.ImportFrom | ast.Import, is_package: bool) -> list[str]:
    """Project modules named by one import statement."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split('.')[0] == 'edgefbg_ros']
    if node.level:
        base = module.split('.') if is_package else module.split('.')[:-1]
        base = base[:len(base) - node.level + 1]
        target = '.'.join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ''
    if target.split('.')[0] != 'edgefbg_ros':
        return []
    out = []
    for alias in node.names:
        sub = f'{target}.{alias.name}'
        out.append(sub if sub in MODULES else target)
    return out


def _imports(module: str, path: Path) -> tuple[set[str], list[str]]:
    """(module-level project imports, 'line: text' of function-level project imports)."""
    tree = ast.parse(path.read_text('utf8'))
    is_package = path.name == '__init__.py'
    top, lazy = set(), []
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        targets = [t for t in _resolve(module, node, is_package) if t in MODULES]
        if not targets:
            continue
        if node in tree.body:
            top.update(targets)
        elif not all((str(path.relative_to(REPO)), t) in ALLOWED_LAZY for t in targets):
            lazy.append(f'{path.relative_to(REPO)}:{node.lineno}: imports {", ".join(targets)}')
    return top, lazy


GRAPH, LAZY = {}, []
for _name, _path in MODULES.items():
    GRAPH[_name], _lazy = _imports(_name, _path)
    LAZY.extend(_lazy)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_analysis_sees_the_package():
    assert len(MODULES) > 60
    assert 'edgefbg_ros.contract' in GRAPH['edgefbg_ros.data.bag.messages']
    assert _cycles({'a': {'b'}, 'b': {'a'}, 'c': {'a'}}) == [['a', 'b']]


def test_no_import_cycle():
    assert _cycles(GRAPH) == []


def test_no_function_level_import_of_project_modules():
    assert LAZY == [], '\n'.join(LAZY)


@pytest.mark.slow
def test_runtime_path_imports_neither_torch_nor_training_code():
    code = ('import sys, edgefbg_ros.nodes.infer, edgefbg_ros.nodes.driver, '
            'edgefbg_ros.nodes.recorder, edgefbg_ros.nodes.player, edgefbg_ros.checks.files; '
            'bad = sorted(m for m in sys.modules if m == "torch" or m.startswith("torch.") '
            'or m.split(".")[:2] in (["edgefbg_ros", "learn"], ["edgefbg_ros", "tune"])); '
            'print(bad)')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == '[]'


TORCH_SIDE = 'edgefbg_ros.learn'
"""The only package whose modules import torch (day calibration, ``learn.calibrate``, included)."""
BUILT_ON_LEARN = ('edgefbg_ros.tune', 'edgefbg_ros.learn.calibrate')


def _imports_torch(path: Path) -> bool:
    for node in ast.walk(ast.parse(path.read_text('utf8'))):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                 [node.module or ''] if isinstance(node, ast.ImportFrom) and not node.level
                 else [])
        if any(n == 'torch' or n.startswith('torch.') for n in names):
            return True
    return False


def test_only_the_training_side_imports_torch():
    """torch is the train extra: the runtime, the data layer, the twin and the CLI's other verbs
    must work where it is not installed (docs/design.md §7)."""
    importers = {name for name, path in MODULES.items() if _imports_torch(path)}
    assert importers, 'the analysis should find the training modules'
    outside = sorted(m for m in importers if not m.startswith(TORCH_SIDE))
    assert outside == [], outside


def test_learn_imports_neither_the_search_nor_the_calibration():
    """The search (tune/) and day calibration (learn/calibrate/) build on the training code,
    never the reverse, so each can change without touching training."""
    back = sorted(f'{m} -> {d}' for m in GRAPH
                  if m.startswith(TORCH_SIDE) and not m.startswith(BUILT_ON_LEARN)
                  for d in GRAPH[m] if d.startswith(BUILT_ON_LEARN))
    assert back == [], back


def test_the_inference_node_imports_no_bag_or_data_set_code():
    """``infer`` reads messages, not bags: it must start where only the runtime's dependencies
    are installed (no mcap, no scipy), e.g. beside a system ROS."""
    code = ('import sys, edgefbg_ros.nodes.infer; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in ("mcap", "scipy", '
            '"optuna", "matplotlib") or m.startswith("edgefbg_ros.data.dataset")))')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == '[]'


ROS_FREE = ('edgefbg_ros.params', 'edgefbg_ros.data', 'edgefbg_ros.runtime', 'edgefbg_ros.sim',
            'edgefbg_ros.learn.train_config', 'edgefbg_ros.viewer.viewer_config',
            'edgefbg_ros.data.bag.record', 'edgefbg_ros.data.bag.play')


@pytest.mark.slow
def test_the_parameter_helper_and_the_ros_free_cores_import_without_rclpy():
    """Configurations are validated by ``edgefbg_ros.params`` (stdlib only), so the recorder's,
    player's, viewer's, training's and the twin's cores load where ROS is not installed."""
    code = (f'import sys, {", ".join(ROS_FREE)}; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "rcl_interfaces", "torch")))')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == '[]'
