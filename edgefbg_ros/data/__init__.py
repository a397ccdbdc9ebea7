"""Data set and bag I/O, ROS-free (docs/design.md §5–§6).

Modules in the order they depend on each other (each imports only those before it):
``messages`` numpy ↔ CDR for the project's topics; ``qos`` offered QoS of bag topics and the
recorder's and player's rules; ``bag_format`` what the bag modules share; ``bag_writer`` and
``repair`` writing and recovering rosbag2 MCAP bags; ``bag_reader`` reading them; ``npz`` the
data set arrays and ``.npz`` files; ``session_bags`` recordings ↔ calibration bags and their
ids; ``pairing`` bags → data sets; ``dataset`` the loader of any source; ``splits``
train/val/test splits; ``record`` and ``play`` the ROS-free cores of the recorder and the
player nodes.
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
