"""The viewer lowers the CPU priority of all its threads, DDS's included (viewer.priority)."""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from edgefbg_ros.viewer.priority import lower_priority
from edgefbg_ros.viewer.viewer_config import ViewerConfig

PROBE = textwrap.dedent('''
    import threading, time
    from pathlib import Path
    from edgefbg_ros.viewer.priority import lower_priority

    def nices():
        out = []
        for stat in Path('/proc/self/task').glob('*/stat'):
            out.append(int(stat.read_text().rsplit(')', 1)[1].split()[16]))
        return sorted(out)

    stop = threading.Event()
    early = threading.Thread(target=stop.wait, daemon=True)
    early.start()                          # like a DDS thread started before the node
    changed = lower_priority({nice})
    late = threading.Thread(target=stop.wait, daemon=True)
    late.start()
    again = lower_priority(3)              # never raises the priority back
    print(changed, again, nices())
''')


def _probe(nice):
    out = subprocess.run([sys.executable, '-c', PROBE.format(nice=nice)], capture_output=True,
                         text=True, check=True, timeout=60).stdout.split(maxsplit=2)
    return int(out[0]), int(out[1]), eval(out[2])   # noqa: S307 - our own printed list


@pytest.mark.skipif(not Path('/proc/self/task').is_dir(), reason='needs Linux /proc')
def test_every_thread_started_before_or_after_is_lowered_and_never_raised():
    changed, again, nices = _probe(7)
    assert changed == 2 and again == 0
    assert nices == [7, 7, 7]


def test_zero_leaves_the_process_alone_and_the_range_is_checked():
    assert lower_priority(0) == 0
    with pytest.raises(ValueError, match=r"parameter 'nice' must be in \[0, 19\], got 20"):
        ViewerConfig(nice=20)
    with pytest.raises(ValueError, match="parameter 'nice'"):
        ViewerConfig(nice=-1)
