"""Data set files: validation, saving and loading (DESIGN §5).

A data set is a ``.npz`` holding ``spectra`` float32 [N,3,125] raw counts, ``wavelengths``
float32 [125] nm, ``points`` float32 [N,21,3] m in ``fbg_base`` (NaN where a marker was lost),
``stamp_ns`` int64 [N], ``session`` and ``setup`` int32 [N], and ``meta`` (a JSON string).
Simulated sets may add ``truth_*`` extras; they are dropped on load unless asked for, because
no tool downstream of the simulator may depend on them.

The checks here are the same as ``shared/checks/contract.py dataset`` (plus a few stricter
ones), so a file written by :func:`save_dataset` always passes the contract check.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from edgefbg_ros.contract import (
    BINS,
    DATASET_KEYS,
    POINTS,
    SPECTRA_PER_SAMPLE,
    TRUTH_PREFIX,
    wavelength_grid,
)

WAVELENGTH_ATOL_NM = 1e-3
"""Allowed deviation of ``wavelengths`` from the contract grid (contract.py uses the same)."""
BASE_MAX_M = 0.02
"""The base marker must lie within this distance of the ``fbg_base`` origin (meters)."""
TIP_MAX_M = 0.35
"""No marker may be farther than this from the base: a 30 cm fiber, in meters not mm."""
MIN_FINITE_MARKERS = 0.9
"""At least this fraction of markers must be finite (NaN only for markers the cameras lost)."""

_REQUIRED = ('spectra', 'wavelengths', 'points', 'stamp_ns', 'session', 'meta')


class DatasetError(ValueError):
    """A data set violates the contract of DESIGN §5; the message names the violation."""


@dataclass
class Dataset:
    """An in-memory data set (DESIGN §5); ``meta`` is the decoded JSON object."""

    spectra: np.ndarray
    wavelengths: np.ndarray
    points: np.ndarray
    stamp_ns: np.ndarray
    session: np.ndarray
    setup: np.ndarray
    meta: dict = field(default_factory=dict)
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    """``truth_*`` arrays (key without the prefix); empty unless loaded with ``with_truth``."""

    def __len__(self) -> int:
        return len(self.spectra)

    def subset(self, idx) -> Dataset:
        """Samples ``idx`` (index array, slice or boolean mask) as a new data set."""
        per_sample = {f.name: getattr(self, f.name)[idx]
                      for f in fields(self) if f.name not in ('wavelengths', 'meta', 'truth')}
        truth = {k: v[idx] if _is_per_sample(v, len(self)) else v for k, v in self.truth.items()}
        return Dataset(wavelengths=self.wavelengths, meta=dict(self.meta), truth=truth,
                       **per_sample)

    def arrays(self) -> dict[str, np.ndarray | str]:
        """The data set as the dict of arrays that :func:`save_dataset` writes."""
        out: dict[str, np.ndarray | str] = {
            'spectra': self.spectra, 'wavelengths': self.wavelengths, 'points': self.points,
            'stamp_ns': self.stamp_ns, 'session': self.session, 'setup': self.setup,
            'meta': json.dumps(self.meta, sort_keys=True),
        }
        out.update({TRUTH_PREFIX + k: v for k, v in self.truth.items()})
        return out

    @property
    def hash(self) -> str:
        """Content hash of the samples (see :func:`dataset_hash`)."""
        return dataset_hash(self.arrays())


def _is_per_sample(value: np.ndarray, n: int) -> bool:
    return isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == n


def _need(cond: bool, what: str) -> None:
    if not cond:
        raise DatasetError(what)


def _as(arrays: Mapping, key: str, dtype, kind: str) -> np.ndarray:
    """``arrays[key]`` converted to ``dtype``; refuses a different kind (e.g. float→int)."""
    value = np.asarray(arrays[key])
    _need(np.issubdtype(value.dtype, kind),
          f"'{key}' must be {np.dtype(dtype).name}, got dtype {value.dtype}")
    return value.astype(dtype, copy=False)


def validate_arrays(arrays: Mapping) -> dict[str, np.ndarray | str]:
    """Check a dict of arrays against DESIGN §5 and return it normalised.

    Dtypes of the right kind are converted (float64 spectra → float32, int ids → int32);
    ``meta`` may be a dict or a JSON string and comes back as a JSON string; a missing
    ``setup`` becomes all zeros ("unknown"). Raises :class:`DatasetError` naming the first
    violation: a missing or unknown key, a wrong dtype or shape, a wavelength axis other than
    the contract grid, non-finite spectra, markers in millimetres or too many lost markers.
    """
    if not isinstance(arrays, Mapping):
        raise DatasetError(f'a data set is a mapping of arrays, got {type(arrays).__name__}')
    missing = [k for k in _REQUIRED if k not in arrays]
    _need(not missing, f'missing key(s) {missing}; a data set needs {list(DATASET_KEYS)}')
    unknown = [k for k in arrays if k not in DATASET_KEYS and not k.startswith(TRUTH_PREFIX)]
    _need(not unknown, f"unknown key(s) {unknown}: extras must start with '{TRUTH_PREFIX}'")

    spectra = _as(arrays, 'spectra', np.float32, np.floating)
    n = len(spectra) if spectra.ndim else 0
    _need(spectra.shape == (n, SPECTRA_PER_SAMPLE, BINS),
          f'spectra must be [N,{SPECTRA_PER_SAMPLE},{BINS}], got {list(spectra.shape)}')
    _need(n > 0, 'the data set is empty (N=0)')
    _need(bool(np.isfinite(spectra).all()),
          f'spectra contain {int((~np.isfinite(spectra)).sum())} non-finite values')

    wavelengths = _as(arrays, 'wavelengths', np.float32, np.floating)
    _need(wavelengths.shape == (BINS,),
          f'wavelengths must be [{BINS}], got {list(wavelengths.shape)}')
    grid = wavelength_grid()
    err = float(np.max(np.abs(wavelengths.astype(np.float64) - grid)))
    _need(err <= WAVELENGTH_ATOL_NM,
          f'wavelengths are not linspace(812, 871, {BINS}) nm (off by up to {err:.4g} nm)')

    points = _as(arrays, 'points', np.float32, np.floating)
    _need(points.shape == (n, POINTS, 3),
          f'points must be [N={n},{POINTS},3], got {list(points.shape)}')
    _need(not bool(np.isinf(points).any()), 'points contain inf (use NaN for lost markers)')
    ok = np.isfinite(points).all(axis=2)
    _need(ok.mean() >= MIN_FINITE_MARKERS,
          f'only {ok.mean():.1%} of markers are finite (need >= {MIN_FINITE_MARKERS:.0%})')
    base = points[:, 0][ok[:, 0]]
    base_off = float(np.abs(base).max()) if base.size else 0.0
    _need(base_off < BASE_MAX_M,
          f'base marker is up to {base_off:.3g} from the fbg_base origin '
          f'(must be < {BASE_MAX_M} m: points are meters in fbg_base)')
    reach = np.linalg.norm(points[ok], axis=-1)
    far = float(reach.max()) if reach.size else 0.0
    _need(far < TIP_MAX_M,
          f'a marker is {far:.3g} from the base (must be < {TIP_MAX_M} m: '
          f'points are meters, not millimeters)')

    stamp_ns = _as(arrays, 'stamp_ns', np.int64, np.integer)
    _need(stamp_ns.shape == (n,), f'stamp_ns must be [N={n}], got {list(stamp_ns.shape)}')
    ids = {}
    for key in ('session', 'setup'):
        if key == 'setup' and key not in arrays:
            ids[key] = np.zeros(n, np.int32)
            continue
        ids[key] = _as(arrays, key, np.int32, np.integer)
        _need(ids[key].shape == (n,), f'{key} must be [N={n}], got {list(ids[key].shape)}')

    meta = arrays['meta']
    if isinstance(meta, np.ndarray):
        meta = str(meta)
    if isinstance(meta, str):
        try:
            meta_obj = json.loads(meta)
        except json.JSONDecodeError as exc:
            raise DatasetError(f'meta is not valid JSON: {exc}') from None
    else:
        meta_obj = meta
    _need(isinstance(meta_obj, dict), f'meta must be a JSON object, got {type(meta_obj).__name__}')
    try:
        meta_text = json.dumps(meta_obj, sort_keys=True)
    except TypeError as exc:
        raise DatasetError(f'meta is not JSON-serialisable: {exc}') from None

    out: dict[str, np.ndarray | str] = {
        'spectra': spectra, 'wavelengths': wavelengths, 'points': points,
        'stamp_ns': stamp_ns, 'session': ids['session'], 'setup': ids['setup'],
        'meta': meta_text,
    }
    out.update({k: np.asarray(v) for k, v in arrays.items() if k.startswith(TRUTH_PREFIX)})
    return out


def dataset_hash(arrays: Mapping) -> str:
    """SHA-256 (first 16 hex digits) of the sample arrays: identifies a data set's content.

    Covers spectra, points, stamps and ids, not ``meta``, so re-saving a data set with other
    provenance text keeps its hash (used for the model's ``edgefbg.trained_on``).
    """
    h = hashlib.sha256()
    for key in ('spectra', 'wavelengths', 'points', 'stamp_ns', 'session', 'setup'):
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


def _from_arrays(arrays: Mapping, with_truth: bool, source: str) -> Dataset:
    try:
        clean = validate_arrays(arrays)
    except DatasetError as exc:
        raise DatasetError(f'{source}: {exc}') from None
    truth = ({k[len(TRUTH_PREFIX):]: clean[k] for k in clean if k.startswith(TRUTH_PREFIX)}
             if with_truth else {})
    return Dataset(spectra=clean['spectra'], wavelengths=clean['wavelengths'],
                   points=clean['points'], stamp_ns=clean['stamp_ns'],
                   session=clean['session'], setup=clean['setup'],
                   meta=json.loads(clean['meta']), truth=truth)


def _read_npz(path: Path, with_truth: bool) -> Dataset:
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files
                      if with_truth or not k.startswith(TRUTH_PREFIX)}
    except (OSError, ValueError, EOFError) as exc:
        raise DatasetError(f'{path}: not a readable .npz data set ({exc})') from None
    return _from_arrays(arrays, with_truth, str(path))


def _is_bag_dir(path: Path) -> bool:
    return path.is_dir() and ((path / 'metadata.yaml').exists() or any(path.glob('*.mcap')))


def _expand(path: Path) -> list[Path]:
    """A path to the data files it stands for: an .npz, a bag, or a directory of them."""
    if not path.exists():
        raise DatasetError(f'{path}: no such file or directory')
    if path.is_file():
        if path.suffix == '.mcap':
            return [path]
        if path.suffix != '.npz':
            raise DatasetError(f'{path}: expected a .npz data set, a bag directory or .mcap')
        return [path]
    if _is_bag_dir(path):
        return [path]
    found = sorted(p for p in path.iterdir()
                   if (p.is_file() and p.suffix == '.npz') or _is_bag_dir(p))
    if not found:
        raise DatasetError(f'{path}: directory holds no .npz data sets and no bags')
    return found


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
           for f in ('spectra', 'points', 'stamp_ns', 'session', 'setup')}
    return Dataset(wavelengths=parts[0].wavelengths, meta={'parts': [p.meta for p in parts]},
                   truth=truth, **cat)


def load_dataset(path_or_paths, *, with_truth: bool = False,
                 tolerance_ms: float | None = None) -> Dataset:
    """Load one or more data sets: ``.npz`` files, directories of them, or bag directories.

    Bags are turned into samples by :func:`edgefbg_ros.data.pairing.dataset_from_bags`
    (``tolerance_ms`` is passed on; default its own). Several sources are concatenated in the
    given order; session and setup ids are kept as stored. ``truth_*`` extras are dropped
    unless ``with_truth`` is set. Raises :class:`DatasetError` naming the file and the
    violation.
    """
    if isinstance(path_or_paths, (str, Path)):
        path_or_paths = [path_or_paths]
    files = [f for p in path_or_paths for f in _expand(Path(p))]
    parts: list[Dataset] = []
    bags = [f for f in files if f.suffix != '.npz']
    for f in files:
        if f.suffix == '.npz':
            parts.append(_read_npz(f, with_truth))
        elif f == bags[0]:
            from edgefbg_ros.data.pairing import dataset_from_bags

            kwargs = {} if tolerance_ms is None else {'tolerance_ms': tolerance_ms}
            arrays, _ = dataset_from_bags(bags, **kwargs)
            parts.append(_from_arrays(arrays, False, ', '.join(map(str, bags))))
    return concat_datasets(parts)
