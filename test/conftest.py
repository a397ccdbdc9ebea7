"""Session-wide test environment.

Every test run gets its own ROS_DOMAIN_ID (so parallel CI jobs on one host never meet) and
localhost-only discovery; subprocesses inherit both. Fast DDS runs on UDP only
(``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``): the suite SIGKILLs nodes on purpose (crash and fault
tests), and a participant killed while holding a shared-memory port can leave later readers
of the same domain without data (eProsima/Fast-DDS#5469, #1144: "shared-memory is corrupted and
the next execution or already running processes can be affected"). The browser test saw it
once in two clean-clone runs on 2026-12-22 (9758cb7): 1 shape in 180 s from an `infer` whose driver
published throughout; it passes alone. Users' nodes keep Fast DDS's default transports.
AMENT_PREFIX_PATH points at the venv so ``get_package_share_directory('edgefbg_ros')`` works
in a pip install.
"""

import os
import sys
from pathlib import Path

from helpers_contract import REFEREE_SKIPPED, referee_available

os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')

REPO = Path(__file__).resolve().parents[1]


def pytest_terminal_summary(terminalreporter):
    """Say how many shared-referee runs were skipped, and why (`helpers_contract`)."""
    if REFEREE_SKIPPED:
        terminalreporter.write_line(
            f'contract: {len(REFEREE_SKIPPED)} extra runs of the shared referee skipped '
            f'({referee_available()}); the package\'s own `edgefbg check` ran in each')


NODE_TESTS = Path(__file__).parent / 'nodes'


def pytest_collection_modifyitems(items):
    """Every test of ``test/nodes/`` runs ROS nodes: mark it ``ros`` (``-m 'not ros'`` leaves them
    out where rclpy is not installed); tests elsewhere that need ROS mark themselves."""
    for item in items:
        if item.path.is_relative_to(NODE_TESTS):
            item.add_marker('ros')
