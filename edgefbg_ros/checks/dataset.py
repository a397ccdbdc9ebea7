"""Rules of the data-set file (docs/design.md §5), as a list of violations.

:func:`dataset_violations` checks a mapping of arrays (what ``np.load`` gives) and reports
every rule it breaks, so a user fixing a recording sees all problems at once; the data-set
loader raises on the first of the same list. :func:`check_dataset` opens a ``.npz`` or a
directory of them without unpickling anything.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from collections.abc import Mapping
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
from edgefbg_ros.errors import FileContentError

REQUIRED_KEYS = ('spectra', 'wavelengths', 'points', 'stamp_ns', 'session', 'meta')
"""Keys every data set has; ``setup`` (all 0 when unknown) and ``sensor`` may be absent."""
ID_KEYS = ('session', 'setup', 'sensor')
WAVELENGTH_ATOL_NM = 1e-3
"""Allowed deviation of ``wavelengths`` from the contract grid."""
BASE_MAX_M = 0.02
"""The base marker lies within this distance of the ``fbg_base`` origin (meters)."""
TIP_MAX_M = 0.35
"""No marker is farther than this from the base: a 30 cm fiber, in meters, not millimeters."""
MIN_FINITE_MARKERS = 0.9
"""At least this fraction of markers is finite (NaN only for markers the cameras lost)."""


def _kind(value: np.ndarray, kind) -> bool:
    return np.issubdtype(value.dtype, kind)


def _spectra(a: Mapping, out: list[str]) -> int | None:
    s = np.asarray(a['spectra'])
    if not _kind(s, np.floating):
        out.append(f"'spectra' must be float32, got dtype {s.dtype}")
        return None
    if s.ndim != 3 or s.shape[1:] != (SPECTRA_PER_SAMPLE, BINS):
        out.append(f'spectra must be [N,{SPECTRA_PER_SAMPLE},{BINS}], got {list(s.shape)}')
        return None
    if len(s) == 0:
        out.append('the data set is empty (N=0)')
        return None
    bad = int((~np.isfinite(s)).sum())
    if bad:
        out.append(f'spectra contain {bad} non-finite values')
    return len(s)


def _wavelengths(a: Mapping, out: list[str]) -> None:
    w = np.asarray(a['wavelengths'])
    if not _kind(w, np.floating) or w.shape != (BINS,):
        out.append(f'wavelengths must be float32 [{BINS}], got {w.dtype} {list(w.shape)}')
        return
    err = float(np.max(np.abs(w.astype(np.float64) - wavelength_grid())))
    if not err <= WAVELENGTH_ATOL_NM:
        out.append(f'wavelengths are not linspace(812, 871, {BINS}) nm '
                   f'(off by up to {err:.4g} nm)')


def _points(a: Mapping, n: int | None, out: list[str]) -> None:
    p = np.asarray(a['points'])
    if not _kind(p, np.floating):
        out.append(f"'points' must be float32, got dtype {p.dtype}")
        return
    if p.ndim != 3 or p.shape[1:] != (POINTS, 3) or (n is not None and len(p) != n):
        out.append(f'points must be [N={n},{POINTS},3], got {list(p.shape)}')
        return
    if np.isinf(p).any():
        out.append('points contain inf (use NaN for lost markers)')
    ok = np.isfinite(p).all(axis=2)
    if ok.mean() < MIN_FINITE_MARKERS:
        out.append(f'only {ok.mean():.1%} of markers are finite '
                   f'(need >= {MIN_FINITE_MARKERS:.0%}; NaN only for lost markers)')
    base = p[:, 0][ok[:, 0]]
    if base.size and float(np.abs(base).max()) >= BASE_MAX_M:
        out.append(f'base marker is up to {float(np.abs(base).max()):.3g} from the fbg_base '
                   f'origin (must be < {BASE_MAX_M} m: points are meters in fbg_base)')
    reach = np.linalg.norm(p[ok], axis=-1)
    if reach.size and float(reach.max()) >= TIP_MAX_M:
        out.append(f'a marker is {float(reach.max()):.3g} from the base (must be < {TIP_MAX_M} '
                   f'm: points are meters, not millimeters)')


def _ids(a: Mapping, n: int | None, out: list[str]) -> dict[str, np.ndarray]:
    stamp = np.asarray(a['stamp_ns'])
    if not _kind(stamp, np.integer) or stamp.ndim != 1 or (n is not None and len(stamp) != n):
        out.append(f'stamp_ns must be int64 [N={n}], got {stamp.dtype} {list(stamp.shape)}')
    ids = {}
    for key in ID_KEYS:
        if key not in a:
            continue
        v = np.asarray(a[key])
        if not _kind(v, np.integer) or v.ndim != 1 or (n is not None and len(v) != n):
            out.append(f'{key} must be int32 [N={n}], got {v.dtype} {list(v.shape)}')
        else:
            ids[key] = v
    return ids


def _nesting(ids: dict[str, np.ndarray], out: list[str]) -> None:
    """Sessions nest in setups, setups in sensors: each inner id has one outer id."""
    for inner, outer in (('session', 'setup'), ('setup', 'sensor')):
        if inner not in ids or outer not in ids:
            continue
        pairs = np.unique(np.stack([ids[inner], ids[outer]], axis=1), axis=0)
        inner_ids, counts = np.unique(pairs[:, 0], return_counts=True)
        split = inner_ids[counts > 1]
        if split.size:
            out.append(f'{inner} {split[:5].tolist()} span several {outer}s '
                       f'({inner}s nest in {outer}s)')


def _meta(a: Mapping, out: list[str]) -> None:
    meta = a['meta']
    if isinstance(meta, np.ndarray):
        if meta.dtype.kind not in 'US' or meta.ndim != 0:
            out.append(f'meta must be a JSON string, got {meta.dtype} {list(meta.shape)}')
            return
        meta = str(meta)
    if isinstance(meta, str):
        try:
            meta = json.loads(meta)
        except json.JSONDecodeError as exc:
            out.append(f'meta is not valid JSON: {exc}')
            return
    if not isinstance(meta, dict):
        out.append(f'meta must be a JSON object, got {type(meta).__name__}')


def dataset_violations(arrays: Mapping) -> list[str]:
    """Every rule of docs/design.md §5 that ``arrays`` breaks (empty: the set is valid)."""
    if not isinstance(arrays, Mapping):
        return [f'a data set is a mapping of arrays, got {type(arrays).__name__}']
    out: list[str] = []
    missing = [k for k in REQUIRED_KEYS if k not in arrays]
    if missing:
        out.append(f'missing key(s) {missing}; a data set needs {list(DATASET_KEYS)}')
    unknown = [k for k in arrays if k not in DATASET_KEYS and k != 'sensor'
               and not k.startswith(TRUTH_PREFIX)]
    if unknown:
        out.append(f"unknown key(s) {unknown}: extras must start with '{TRUTH_PREFIX}'")
    n = _spectra(arrays, out) if 'spectra' in arrays else None
    if 'wavelengths' in arrays:
        _wavelengths(arrays, out)
    if 'points' in arrays:
        _points(arrays, n, out)
    if 'stamp_ns' in arrays:
        _nesting(_ids(arrays, n, out), out)
    if 'meta' in arrays:
        _meta(arrays, out)
    return out


def read_npz(path: Path, what: str = 'data set') -> dict[str, np.ndarray]:
    """All arrays of a ``.npz`` without unpickling; FileContentError names the file and why."""
    try:
        if not zipfile.is_zipfile(path):
            raise FileContentError(f'{path}: not a .npz {what} (no zip archive; truncated, or '
                                   'another kind of file)')
    except OSError as exc:
        raise FileContentError(f'{path}: cannot read ({exc})') from None
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except ValueError as exc:
        if 'allow_pickle' in str(exc):
            raise FileContentError(f'{path}: holds object arrays (pickled data), which a {what} '
                                   'never contains; refusing to unpickle it') from None
        raise FileContentError(f'{path}: not a readable .npz {what} ({exc})') from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as exc:
        raise FileContentError(f'{path}: not a readable .npz {what} '
                               f'({type(exc).__name__}: {exc})') from None


def check_dataset(path: Path) -> list[str]:
    """Violations of §5 by a ``.npz`` file or by each ``.npz`` of a directory."""
    if path.is_dir():
        files = sorted(path.rglob('*.npz'))
        if not files:
            return [f'{path}: directory holds no .npz data sets']
    elif path.exists():
        files = [path]
    else:
        return [f'{path}: no such file or directory']
    out = []
    for f in files:
        try:
            arrays = read_npz(f)
        except FileContentError as exc:
            out.append(str(exc))
            continue
        out.extend(f'{f}: {v}' if len(files) > 1 else v for v in dataset_violations(arrays))
    return out
