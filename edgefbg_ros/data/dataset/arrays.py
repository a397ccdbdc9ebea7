"""Data set arrays and their ``.npz`` files (docs/design.md §5).

A data set holds ``spectra`` float32 [N,3,125] raw counts, ``wavelengths`` float32 [125] nm,
``points`` float32 [N,21,3] m in ``fbg_base`` (NaN where a marker was lost), ``stamp_ns``
int64 [N], ``session``, ``setup`` and (optional) ``sensor`` int32 [N], and ``meta`` (a JSON
string). Simulated sets may add ``truth_*`` extras; they are dropped on load unless asked
for, because no tool downstream of the simulator may depend on them.

The rules are those of ``edgefbg check dataset`` (:mod:`edgefbg_ros.checks.dataset`): a set
that breaks one is refused here with the first violation, so a file written by
:func:`save_dataset` always passes the check. Files are opened with
:func:`edgefbg_ros.checks.dataset.read_npz`, which never unpickles and turns a truncated or
damaged archive into one line naming the file.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from edgefbg_ros.checks.dataset import dataset_violations, read_npz
from edgefbg_ros.contract import TRUTH_PREFIX
from edgefbg_ros.errors import DatasetError, FileContentError  # noqa: F401 (re-exported)

ID_KEYS = ('session', 'setup', 'sensor')
"""Per-sample integer ids; ``setup`` and ``sensor`` are all 0 ("unknown") when absent."""
HASHED_KEYS = ('spectra', 'wavelengths', 'points', 'stamp_ns', 'session', 'setup')
"""What :func:`dataset_hash` covers (``sensor`` is not: adding the column keeps the hash)."""


@dataclass
class Dataset:
    """An in-memory data set (docs/design.md §5); ``meta`` is the decoded JSON object."""

    spectra: np.ndarray
    wavelengths: np.ndarray
    points: np.ndarray
    stamp_ns: np.ndarray
    session: np.ndarray
    setup: np.ndarray
    sensor: np.ndarray | None = None
    """Which physical fiber; None becomes all zeros."""
    meta: dict = field(default_factory=dict)
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    """``truth_*`` arrays (key without the prefix); empty unless loaded with ``with_truth``."""

    def __post_init__(self) -> None:
        """Fill a missing ``sensor`` column with zeros ("unknown")."""
        if self.sensor is None:
            self.sensor = np.zeros(len(self.spectra), np.int32)

    def __len__(self) -> int:
        return len(self.spectra)

    def recording_keys(self) -> np.ndarray:
        """``[N, 3]`` (sensor, setup, session): which recording each sample is of (§5).

        What a model of the recent past is run along, recording by recording
        (docs/design.md §4), and what splits of whole recordings group by.
        """
        return np.stack([self.sensor, self.setup, self.session], axis=1)

    def subset(self, idx) -> Dataset:
        """Samples ``idx`` (index array, slice or boolean mask) as a new data set."""
        per_sample = {f.name: getattr(self, f.name)[idx]
                      for f in fields(self) if f.name not in ('wavelengths', 'meta', 'truth')}
        truth = {k: v[idx] if is_per_sample(v, len(self)) else v for k, v in self.truth.items()}
        return Dataset(wavelengths=self.wavelengths, meta=dict(self.meta), truth=truth,
                       **per_sample)

    def arrays(self) -> dict[str, np.ndarray | str]:
        """The data set as the dict of arrays that :func:`save_dataset` writes."""
        out: dict[str, np.ndarray | str] = {
            'spectra': self.spectra, 'wavelengths': self.wavelengths, 'points': self.points,
            'stamp_ns': self.stamp_ns, 'session': self.session, 'setup': self.setup,
            'sensor': self.sensor, 'meta': json.dumps(self.meta, sort_keys=True),
        }
        out.update({TRUTH_PREFIX + k: v for k, v in self.truth.items()})
        return out

    @property
    def hash(self) -> str:
        """Content hash of the samples (see :func:`dataset_hash`)."""
        return dataset_hash(self.arrays())


def is_per_sample(value, n: int) -> bool:
    """Whether ``value`` is an array with one entry per sample of an ``n``-sample set."""
    return isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == n


def _meta_text(meta) -> str:
    if isinstance(meta, np.ndarray):
        meta = str(meta)
    obj = json.loads(meta) if isinstance(meta, str) else meta
    try:
        return json.dumps(obj, sort_keys=True)
    except TypeError as exc:
        raise DatasetError(f'meta is not JSON-serialisable: {exc}') from None


def validate_arrays(arrays: Mapping) -> dict[str, np.ndarray | str]:
    """Check a dict of arrays against docs/design.md §5 and return it normalised.

    Dtypes of the right kind are converted (float64 spectra → float32, int ids → int32);
    ``meta`` may be a dict or a JSON string and comes back as a JSON string; a missing
    ``setup`` or ``sensor`` becomes all zeros ("unknown"). Raises :class:`DatasetError`
    naming the first violation of :func:`~edgefbg_ros.checks.dataset.dataset_violations`.
    """
    problems = dataset_violations(arrays)
    if problems:
        more = f' (and {len(problems) - 1} more)' if len(problems) > 1 else ''
        raise DatasetError(problems[0] + more)
    n = len(arrays['spectra'])
    out: dict[str, np.ndarray | str] = {
        'spectra': np.asarray(arrays['spectra']).astype(np.float32, copy=False),
        'wavelengths': np.asarray(arrays['wavelengths']).astype(np.float32, copy=False),
        'points': np.asarray(arrays['points']).astype(np.float32, copy=False),
        'stamp_ns': np.asarray(arrays['stamp_ns']).astype(np.int64, copy=False),
    }
    for key in ID_KEYS:
        out[key] = (np.asarray(arrays[key]).astype(np.int32, copy=False) if key in arrays
                    else np.zeros(n, np.int32))
    out['meta'] = _meta_text(arrays['meta'])
    out.update({k: np.asarray(v) for k, v in arrays.items() if k.startswith(TRUTH_PREFIX)})
    return out


def dataset_hash(arrays: Mapping) -> str:
    """SHA-256 (first 16 hex digits) of the sample arrays: identifies a data set's content.

    Covers :data:`HASHED_KEYS`, not ``meta``, so re-saving a data set with other provenance
    text keeps its hash (used for the model's ``edgefbg.trained_on``).
    """
    h = hashlib.sha256()
    for key in HASHED_KEYS:
        if key in arrays:
            h.update(key.encode())
            h.update(np.ascontiguousarray(arrays[key]).tobytes())
    return h.hexdigest()[:16]


def save_dataset(path: str | Path, arrays: Mapping | Dataset) -> Path:
    """Validate ``arrays`` (or a :class:`Dataset`) and write it as a compressed ``.npz``.

    ``meta['hash']`` is set to :func:`dataset_hash` of what is written. Writes to a temporary
    file first, so an interrupted save never leaves a half-written data set behind.
    """
    if isinstance(arrays, Dataset):
        arrays = arrays.arrays()
    clean = validate_arrays(arrays)
    meta = json.loads(clean['meta'])
    meta['hash'] = dataset_hash(clean)
    clean['meta'] = np.asarray(json.dumps(meta, sort_keys=True))
    path = Path(path)
    if path.suffix != '.npz':
        path = path.with_name(path.name + '.npz')
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.tmp.npz')
    np.savez_compressed(tmp, **clean)
    tmp.replace(path)
    return path


def dataset_from_arrays(arrays: Mapping, *, with_truth: bool = False,
                        source: str = '') -> Dataset:
    """A :class:`Dataset` of validated ``arrays``; errors start with ``source`` when given."""
    try:
        clean = validate_arrays(arrays)
    except DatasetError as exc:
        raise DatasetError(f'{source}: {exc}' if source else str(exc)) from None
    truth = ({k[len(TRUTH_PREFIX):]: clean[k] for k in clean if k.startswith(TRUTH_PREFIX)}
             if with_truth else {})
    return Dataset(spectra=clean['spectra'], wavelengths=clean['wavelengths'],
                   points=clean['points'], stamp_ns=clean['stamp_ns'],
                   session=clean['session'], setup=clean['setup'], sensor=clean['sensor'],
                   meta=json.loads(clean['meta']), truth=truth)


def read_dataset_npz(path: str | Path, *, with_truth: bool = False) -> Dataset:
    """One ``.npz`` data set; :class:`DatasetError` in one line naming the file otherwise."""
    try:
        arrays = read_npz(Path(path))
    except FileContentError as exc:
        raise DatasetError(str(exc)) from None
    if not with_truth:
        arrays = {k: v for k, v in arrays.items() if not k.startswith(TRUTH_PREFIX)}
    return dataset_from_arrays(arrays, with_truth=with_truth, source=str(path))


def concat_datasets(parts: Sequence[Dataset]) -> Dataset:
    """Concatenate data sets that share the wavelength axis; ``meta`` lists the parts'."""
    if not parts:
        raise DatasetError('nothing to concatenate')
    if len(parts) == 1:
        return parts[0]
    for p in parts[1:]:
        if not np.array_equal(p.wavelengths, parts[0].wavelengths):
            raise DatasetError('data sets with different wavelength axes cannot be combined')
    keys = set(parts[0].truth)
    truth = ({k: np.concatenate([p.truth[k] for p in parts]) for k in keys}
             if all(set(p.truth) == keys for p in parts) else {})
    cat = {f: np.concatenate([getattr(p, f) for p in parts])
           for f in ('spectra', 'points', 'stamp_ns', 'session', 'setup', 'sensor')}
    return Dataset(wavelengths=parts[0].wavelengths, meta={'parts': [p.meta for p in parts]},
                   truth=truth, **cat)
