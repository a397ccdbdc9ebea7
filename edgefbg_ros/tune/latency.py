"""Inference cost of a trial's exported model, as the inference node would pay it.

``ort_ms`` in the trial tables is the median wall time of one batch-1 call of the runtime's
``ShapeModel.predict`` (onnxruntime, CPU, one intra-op thread, no spinning) on the trial's ONNX
file: scaling, network and inverse scaling, the file the inference node would load (docs/
design.md §4). Loading it through the runtime's class also checks the file against the model
contract. One thread keeps timings comparable on a shared machine.
"""

from __future__ import annotations

import time
from pathlib import Path
from statistics import median

import numpy as np

from edgefbg_ros.runtime.onnx_model import ShapeModel

WARMUP_CALLS = 10
MIN_TIMED_CALLS = 20
"""Calls always timed, however long they take."""


def onnx_latency_ms(path: Path, sample: np.ndarray, *, repeats: int = 200,
                    budget_s: float = 2.0) -> float:
    """Median ms of one batch-1 ``predict`` of the ONNX model at ``path`` after warm-up.

    Times ``repeats`` calls, or fewer (but at least ``MIN_TIMED_CALLS``) when they take longer
    than ``budget_s`` together; ``sample`` is ``[N, 3, 125]`` spectra, the first one is fed.
    """
    model = ShapeModel(path, intra_op_threads=1)
    one = np.ascontiguousarray(sample[:1], dtype=np.float32)
    for _ in range(WARMUP_CALLS):
        model.predict(one)
    times, stop = [], time.perf_counter() + budget_s
    while len(times) < repeats and (len(times) < MIN_TIMED_CALLS or time.perf_counter() < stop):
        t0 = time.perf_counter()
        model.predict(one)
        times.append(time.perf_counter() - t0)
    return 1e3 * median(times)
