"""Score the shapes a live session recorded (``edgefbg evaluate --data BAG --recorded``).

A live bag holds ``/fbg/shape`` (PoseArray, stamped with the stamp of the spectra it was
computed from, docs/design.md §3) next to ``/mocap/markers``. Each shape is paired with the mocap
frame nearest in header stamp, within the same tolerance and with the same helpers that pair
spectra with mocap for a data set (:mod:`edgefbg_ros.data.dataset.pairing`), so the recorded
result and ``edgefbg evaluate --model`` on the same bag score the very same samples; a lab's
mocap (world frame, base pose, unlabeled markers) is read by the same
:func:`~edgefbg_ros.data.dataset.pairing.read_mocap`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edgefbg_ros.contract import POINTS, TOPIC_SHAPE
from edgefbg_ros.data.dataset.mocap import MocapOptions
from edgefbg_ros.data.dataset.pairing import (
    DEFAULT_TOLERANCE_MS,
    BagPairing,
    mocap_refusal_line,
    nearest_by_stamp,
    read_mocap,
    read_posearray_topic,
)
from edgefbg_ros.errors import BagError


def recorded_shapes(bags, tolerance_ms: float = DEFAULT_TOLERANCE_MS,
                    mocap: MocapOptions | None = None) -> tuple[np.ndarray, np.ndarray, str]:
    """``(pred [N,21,3], truth [N,21,3], summary)`` from the recorded shapes of ``bags``.

    ``summary`` says per bag how many shapes were paired and how many were dropped and why.
    ``mocap``: how the markers relate to the contract, as for a data set (``read_mocap``).
    Raises BagError when a bag has no ``/fbg/shape`` messages or nothing could be paired.
    """
    if isinstance(bags, (str, Path)):
        bags = [bags]
    preds, truths, lines = [], [], []
    for bag in map(Path, bags):
        s_stamp, shapes = read_posearray_topic(bag, TOPIC_SHAPE)
        if not len(s_stamp):
            raise BagError(f'{bag}: no usable {TOPIC_SHAPE} messages; --recorded needs a bag '
                           'recorded while the inference node was running')
        m_rep = BagPairing(bag=str(bag), session=0, setup=0)
        m_stamp, markers = read_mocap(bag, mocap, tolerance_ms, m_rep)
        finite = np.isfinite(shapes).all(axis=(1, 2))
        if len(m_stamp):
            idx, dt = nearest_by_stamp(s_stamp, m_stamp)
            within = np.abs(dt) <= tolerance_ms * 1e6
        else:
            idx = np.zeros(len(s_stamp), np.int64)
            within = np.zeros(len(s_stamp), bool)
        tracked = within.copy()
        tracked[within] = np.isfinite(markers[idx[within]]).any(axis=(1, 2))
        keep = finite & tracked
        preds.append(shapes[keep])
        truths.append(markers[idx[keep]] if keep.any() else np.zeros((0, POINTS, 3)))
        refused = mocap_refusal_line(m_rep.dropped, m_rep.mocap)
        lines.append(f'{bag}: {len(s_stamp)} shapes, {len(m_stamp)} mocap frames -> '
                     f'{int(keep.sum())} paired within {tolerance_ms:g} ms; dropped '
                     f'{int((~finite).sum())} non-finite shapes, '
                     f'{int((finite & ~within).sum())} without mocap in tolerance, '
                     f'{int((finite & within & ~tracked).sum())} with every marker lost'
                     + (f' ({refused})' if refused else ''))
    pred = np.concatenate(preds)
    if not len(pred):
        raise BagError('no recorded shape could be paired with mocap:\n' + '\n'.join(lines))
    return pred, np.concatenate(truths).astype(np.float32), '; '.join(lines)
