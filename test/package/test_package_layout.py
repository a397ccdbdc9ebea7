"""The colcon layout: a ``setup.py install``-style build puts what ``ros2 run`` needs in place.

colcon's ament_python build runs ``setup.py egg_info ... build ... install --prefix ...
--single-version-externally-managed``; setup.cfg's ``install_scripts=$base/lib/edgefbg_ros``
is what makes the console scripts land where ``ros2 run`` looks (docs/ros2_ml_ecosystem.md §1.2).
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def prefix(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('colcon')
    r = subprocess.run([sys.executable, 'setup.py', '-q', 'egg_info', '--egg-base', str(tmp),
                        'build', '--build-base', str(tmp / 'build'),
                        'install', '--prefix', str(tmp / 'install'),
                        '--record', str(tmp / 'record.txt'),
                        '--single-version-externally-managed'],
                       cwd=REPO, capture_output=True, text=True, timeout=120,
                       env={**os.environ, 'PYTHONDONTWRITEBYTECODE': '1'})
    assert r.returncode == 0, r.stdout + r.stderr
    return tmp / 'install'


@pytest.mark.parametrize('exe', ['driver', 'infer', 'recorder', 'player'])
def test_executables_under_lib_package(prefix, exe):
    path = prefix / 'lib' / 'edgefbg_ros' / exe
    assert path.is_file() and os.access(path, os.X_OK)
    assert f"'console_scripts', '{exe}'" in path.read_text()
    assert not (prefix / 'bin' / exe).exists()
    site = next(prefix.glob('lib/python*/site-packages'))
    entry_points = next(site.glob('edgefbg_ros*-info/entry_points.txt')).read_text()
    assert f'{exe} = edgefbg_ros.nodes.{exe}:main' in entry_points


def test_share_directory(prefix):
    share = prefix / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'edgefbg_ros').is_file()
    package_xml = (share / 'edgefbg_ros' / 'package.xml').read_text()
    assert package_xml == (REPO / 'package.xml').read_text()
    for yaml in ('driver.yaml', 'infer.yaml'):
        assert (share / 'edgefbg_ros' / 'config' / yaml).is_file()
    assert (share / 'edgefbg_ros' / 'launch' / 'edgefbg.launch.xml').is_file()
    for model in [*REPO.glob('models/*.onnx'), *REPO.glob('models/*.md')]:
        assert (share / 'edgefbg_ros' / 'models' / model.name).is_file(), model.name


def test_installed_package_finds_its_share_directory(prefix):
    site = next(prefix.glob('lib/python*/site-packages'))
    assert (site / 'edgefbg_ros' / 'nodes' / 'infer.py').is_file()
    assert not (site / 'test').exists() and not (site / 'benchmarks').exists()
    shapes = site / 'edgefbg_ros' / 'sim' / 'real_shapes'
    for name in ('1606_3min_first', '1606_3min_second'):
        assert (shapes / name / 'label.txt.gz').stat().st_size > 1_000_000
    assert 'MIT License' in (shapes / 'LICENSE').read_text()
    code = ('import edgefbg_ros.nodes.common as c; '
            'print(c.__file__); print(c.find_share_file("config/infer.yaml"))')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60,
                       cwd=prefix, env={**os.environ, 'PYTHONPATH': str(site),
                                        'AMENT_PREFIX_PATH': str(prefix)})
    assert r.returncode == 0, r.stderr
    module, found = r.stdout.split()[-2:]
    assert Path(module).is_relative_to(site)
    assert Path(found) == prefix / 'share' / 'edgefbg_ros' / 'config' / 'infer.yaml'
