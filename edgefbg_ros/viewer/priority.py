"""Lower this process's CPU priority: a live page must not slow the sensor pipeline.

On a small machine (the 2-core lab PC beside the spectrometer) the viewer and a browser on the
same host cost about a core at 40 page updates/s, as much as driver + infer + recorder at
100 Hz (benchmarks/README.md, "with the viewer"). A niceness above the pipeline's lets the
kernel's scheduler give the pipeline the CPU first and the page what is left.

Linux keeps a niceness per thread and ``os.nice`` changes only the calling thread's, while
ROS 2 and DDS start their threads before a node exists; so every thread of the process is
reniced (``/proc/self/task``), and threads started later inherit it from their creator.
"""

from __future__ import annotations

import os
from pathlib import Path

MAX_NICENESS = 19


def lower_priority(niceness: int) -> int:
    """Set every thread of this process to at least ``niceness`` (0..19); the threads changed.

    Never raises the priority (lowering niceness needs privileges and is not what a viewer
    should do); a thread that ended meanwhile is skipped.
    """
    if niceness <= 0:
        return 0
    target = min(int(niceness), MAX_NICENESS)
    tasks = Path('/proc/self/task')
    tids = [int(t.name) for t in tasks.iterdir()] if tasks.is_dir() else [0]
    changed = 0
    for tid in tids:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < target:
                os.setpriority(os.PRIO_PROCESS, tid, target)
                changed += 1
        except ProcessLookupError:
            continue
    return changed
