"""Data set and bag I/O, ROS-free (DESIGN §5–§6).

``dataset``: the ``.npz`` data set contract; ``splits``: train/val/test splits; ``messages``:
numpy ↔ CDR for the project's topics; ``bag``: rosbag2 MCAP writer and reader; ``pairing``:
spectra ↔ mocap pairing that turns bags into data sets.
"""

from edgefbg_ros.data.dataset import (
    Dataset,
    DatasetError,
    dataset_hash,
    load_dataset,
    save_dataset,
    validate_arrays,
)
from edgefbg_ros.data.splits import Split, SplitKind, split_indices

__all__ = [
    'Dataset', 'DatasetError', 'Split', 'SplitKind', 'dataset_hash', 'load_dataset',
    'save_dataset', 'split_indices', 'validate_arrays',
]
