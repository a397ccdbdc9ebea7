"""Data sets from any source: ``.npz`` files, directories of them, bags (docs/design.md §5–§6).

:func:`load_dataset` is the one loader every tool uses (``train``, ``evaluate``, ``dataset``,
``baseline``, the replay driver): ``.npz`` files through
:mod:`edgefbg_ros.data.dataset.arrays`, bag directories and ``.mcap`` files through
:mod:`edgefbg_ros.data.dataset.pairing`. The data set type and its file functions are
re-exported here, as the names the rest of the package imports.
"""

from __future__ import annotations

from pathlib import Path

from edgefbg_ros.data.dataset.arrays import (
    Dataset,
    DatasetError,
    concat_datasets,
    dataset_from_arrays,
    dataset_hash,
    read_dataset_npz,
    save_dataset,
    validate_arrays,
)
from edgefbg_ros.data.dataset.pairing import dataset_from_bags

__all__ = ['Dataset', 'DatasetError', 'concat_datasets', 'dataset_hash', 'load_dataset',
           'save_dataset', 'validate_arrays']


def _is_bag_dir(path: Path) -> bool:
    return path.is_dir() and ((path / 'metadata.yaml').exists() or any(path.glob('*.mcap')))


def _expand(path: Path) -> list[Path]:
    """A path to the data files it stands for: an .npz, a bag, or a directory of them."""
    if not path.exists():
        raise DatasetError(f'{path}: no such file or directory')
    if path.is_file():
        if path.suffix not in ('.npz', '.mcap'):
            raise DatasetError(f'{path}: expected a .npz data set, a bag directory or .mcap')
        return [path]
    if _is_bag_dir(path):
        return [path]
    found = sorted(p for p in path.iterdir()
                   if (p.is_file() and p.suffix == '.npz') or _is_bag_dir(p))
    if not found:
        raise DatasetError(f'{path}: directory holds no .npz data sets and no bags')
    return found


def load_dataset(path_or_paths, *, with_truth: bool = False,
                 tolerance_ms: float | None = None) -> Dataset:
    """Load one or more data sets: ``.npz`` files, directories of them, or bag directories.

    Bags are turned into samples by :func:`edgefbg_ros.data.dataset.pairing.dataset_from_bags`
    (``tolerance_ms`` is passed on; default its own). Several sources are concatenated in the
    given order; ids are kept as stored. ``truth_*`` extras are dropped unless ``with_truth``
    is set. Raises :class:`DatasetError` (one line, naming the file and the violation) for a
    bad ``.npz``, and :class:`~edgefbg_ros.data.bag.format.BagError` for an unreadable bag.
    """
    if isinstance(path_or_paths, (str, Path)):
        path_or_paths = [path_or_paths]
    files = [f for p in path_or_paths for f in _expand(Path(p))]
    parts: list[Dataset] = []
    bags = [f for f in files if f.suffix != '.npz']
    for f in files:
        if f.suffix == '.npz':
            parts.append(read_dataset_npz(f, with_truth=with_truth))
        elif f == bags[0]:
            kwargs = {} if tolerance_ms is None else {'tolerance_ms': tolerance_ms}
            arrays, _ = dataset_from_bags(bags, **kwargs)
            parts.append(dataset_from_arrays(arrays, source=', '.join(map(str, bags))))
    return concat_datasets(parts)
