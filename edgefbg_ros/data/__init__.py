"""Data I/O, ROS-free (docs/design.md §5–§6), in two packages.

- :mod:`edgefbg_ros.data.bag` — rosbag2 MCAP bags: the messages (numpy ↔ CDR), their QoS, the
  on-disk format, the reader, the writer, repair of a cut bag, and the ROS-free loops of the
  recorder and the player;
- :mod:`edgefbg_ros.data.dataset` — data sets: the arrays and their ``.npz`` files, loading
  from any source, pairing bags into data sets, recordings ↔ bags, train/val/test splits.

``dataset`` uses ``bag``, never the reverse. This package's own names (``Dataset``,
``load_dataset``, ...) are the data-set API kept where users import it; they load on first use,
so importing :mod:`edgefbg_ros.data.bag.messages` (the inference node does) does not pull in
the bag reader's dependencies.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    'Dataset': 'load', 'DatasetError': 'load', 'dataset_hash': 'load', 'load_dataset': 'load',
    'save_dataset': 'load', 'validate_arrays': 'load',
    'Split': 'splits', 'SplitKind': 'splits', 'split_indices': 'splits',
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """The data-set API, imported on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(f'{__name__}.dataset.{_EXPORTS[name]}'), name)
