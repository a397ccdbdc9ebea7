"""The shape model: one ONNX file, validated against docs/design.md §4 when it is loaded.

A model that does not match what the inference node will feed it (input name, dtype, the
``[N, 3, 125]`` layout, a dynamic batch, the ``[N, 21, 3]`` output, the ``edgefbg.*`` metadata)
is refused with a :class:`ModelContractError` that names the mismatch, instead of failing at
the first message or, worse, publishing shapes from misread spectra. Lessons from Isaac ROS
users with custom models (docs/ros2_ml_ecosystem.md §2.1): check names, shapes and dtypes at load.

A graph can pass every static check and still fail when run (a Reshape to a fixed size, an
operator the provider lacks): the model is therefore also run once on batches of 1 and 2 at
load (:data:`PROBE_BATCHES`), and :meth:`ShapeModel.warmup` runs every batch size the node
will use; a failure is a :class:`ModelContractError` naming the file and the batch size, so
``infer``, ``edgefbg evaluate`` and ``edgefbg demo`` refuse the file at start with one line.
"""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

from edgefbg_ros.checks.model_file import WAVELENGTH_TOL_NM, io_violations, metadata_violations
from edgefbg_ros.contract import (
    BINS,
    METADATA_PREFIX,
    MODEL_INPUT,
    MODEL_OUTPUT,
    MODEL_SIGMA_OUTPUT,
    POINTS,
    SPECTRA_PER_SAMPLE,
)
from edgefbg_ros.errors import ModelContractError  # noqa: F401 (re-exported)

log = logging.getLogger(__name__)


PROBE_BATCHES = (1, 2)
"""Batch sizes run once at load: one sample, and a batch (a hidden fixed batch fails here)."""

PROVIDER_ALIASES = {
    'cpu': 'CPUExecutionProvider',
    'cuda': 'CUDAExecutionProvider',
    'tensorrt': 'TensorrtExecutionProvider',
    'trt': 'TensorrtExecutionProvider',
}


def resolve_providers(requested: list[str] | tuple[str, ...] | str | None) -> list[str]:
    """Execution providers to use: the requested ones that are available, then CPU.

    ``None`` or empty means CPU only. Names may be aliases (``cpu``, ``cuda``, ``tensorrt``) or
    full onnxruntime names. Unavailable providers are skipped with a warning so that one
    parameter file serves machines with and without a GPU; CPU is always the last fallback.
    """
    if isinstance(requested, str):
        requested = [p for p in requested.replace(',', ' ').split() if p]
    available = ort.get_available_providers()
    chosen: list[str] = []
    for name in requested or []:
        full = PROVIDER_ALIASES.get(name.lower(), name)
        if full not in available:
            log.warning('execution provider %s is not available here (have %s); skipped',
                        full, ', '.join(available))
        elif full not in chosen:
            chosen.append(full)
    if 'CPUExecutionProvider' not in chosen:
        chosen.append('CPUExecutionProvider')
    return chosen


PREDICT_CHUNK = 2048
"""`ShapeModel.predict` runs at most this many samples per onnxruntime call: the shipped CNN's
activations take ~0.45 MB per sample, so one call on a 52,800-sample data set took 23 GB and
was killed for memory (59fbb29)."""


class ShapeModel:
    """An ONNX shape model: ``predict(spectra [N,3,125] counts) -> points [N,21,3] m``.

    ``providers``: execution providers (see :func:`resolve_providers`); ``intra_op_threads``:
    onnxruntime intra-op threads, 0 = its default (one per core); ``spin``: let idle
    onnxruntime threads spin (lower latency, but burns CPU that a small shared machine needs).
    """

    def __init__(self, path: str | Path, *, providers=None, intra_op_threads: int = 0,
                 spin: bool = False) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f'model file not found: {self.path}')
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(intra_op_threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.add_session_config_entry('session.intra_op.allow_spinning', '1' if spin else '0')
        self.providers = resolve_providers(providers)
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=opts,
                                                providers=self.providers)
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelContractError(f'{self.path}: not a loadable ONNX model: {exc}') from exc
        self.metadata = self._read_metadata()
        self._validate_io()
        self._validate_metadata()
        digest = hashlib.sha256(self.path.read_bytes()).hexdigest()
        self.sha256 = digest
        self.model_id = f'{self.path.stem}@{digest[:12]}'
        self._output_names = [MODEL_OUTPUT]
        sigma = [o for o in self.session.get_outputs() if o.name == MODEL_SIGMA_OUTPUT]
        self.sigma_columns = 0 if not sigma else (1 if len(sigma[0].shape) == 2 else 3)
        """Columns of :meth:`predict_packed` after the 3 of a point: 1 (an isotropic sigma),
        3 (one per coordinate), 0 (the model has no ``points_sigma``, docs/design.md §4)."""
        self._run_options = ort.RunOptions()
        self._run_options.log_severity_level = 4  # a failed call raises; callers report it
        self.warmup(PROBE_BATCHES)

    def _fail(self, what: str) -> ModelContractError:
        return ModelContractError(f'{self.path.name}: {what} (docs/design.md §4)')

    def _read_metadata(self) -> dict[str, str]:
        raw = self.session.get_modelmeta().custom_metadata_map
        return {k[len(METADATA_PREFIX):]: v for k, v in raw.items()
                if k.startswith(METADATA_PREFIX)}

    def _validate_io(self) -> None:
        problems = io_violations(self.session.get_inputs(), self.session.get_outputs())
        if problems:
            raise self._fail('; '.join(problems))

    def _validate_metadata(self) -> None:
        raw = self.session.get_modelmeta().custom_metadata_map
        problems = metadata_violations(raw)
        if problems:
            raise self._fail('; '.join(problems))

    @property
    def wavelength_axis(self) -> np.ndarray:
        """The bin centres (nm) the model was trained on, from its metadata."""
        return np.linspace(float(self.metadata['wavelength_min_nm']),
                           float(self.metadata['wavelength_max_nm']),
                           int(self.metadata['bins']))

    def check_wavelengths(self, wavelengths) -> str | None:
        """Compare a received wavelength axis with the model's; the mismatch in words, or None."""
        wl = np.asarray(wavelengths, dtype=np.float64).ravel()
        want = self.wavelength_axis
        if wl.shape != want.shape:
            return f'wavelength axis has {wl.size} bins, the model expects {want.size}'
        if not np.isfinite(wl).all():
            return 'wavelength axis has non-finite values'
        err = np.abs(wl - want)
        if err.max() > WAVELENGTH_TOL_NM:
            k = int(err.argmax())
            return (f'wavelength bin {k} is {wl[k]:.3f} nm, the model expects {want[k]:.3f} nm '
                    f'({want[0]:.1f}..{want[-1]:.1f} nm, {want.size} bins)')
        return None

    @staticmethod
    def _checked(spectra: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(spectra, dtype=np.float32)
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3 or x.shape[1:] != (SPECTRA_PER_SAMPLE, BINS):
            raise ValueError(f'spectra must be [N, {SPECTRA_PER_SAMPLE}, {BINS}], '
                             f'got {list(x.shape)}')
        return x

    def predict(self, spectra: np.ndarray) -> np.ndarray:
        """Run the model: float32 ``[N, 3, 125]`` raw counts -> float32 ``[N, 21, 3]`` m.

        Any N: more than `PREDICT_CHUNK` samples run in chunks of that size.
        """
        return self._chunked(self._run, self._checked(spectra))

    @staticmethod
    def _chunked(run, x: np.ndarray) -> np.ndarray:
        """``run`` over ``x`` in calls of at most `PREDICT_CHUNK` samples."""
        if len(x) > PREDICT_CHUNK:
            return np.concatenate([run(x[i:i + PREDICT_CHUNK])
                                   for i in range(0, len(x), PREDICT_CHUNK)])
        return run(x)

    @property
    def has_sigma(self) -> bool:
        """Whether the model gives ``points_sigma`` (docs/design.md §4)."""
        return self.sigma_columns > 0

    def predict_packed(self, spectra: np.ndarray) -> np.ndarray:
        """Points and their sigmas in one array: ``[N, 21, 3 + sigma_columns]`` m.

        What the inference node's batch runner carries from the model to the shape sink
        (:mod:`edgefbg_ros.runtime.sink`), one array per call so a sample whose sigma is not
        finite counts as a non-finite prediction. A model without ``points_sigma`` gives the
        points alone, as :meth:`predict`.
        """
        if not self.has_sigma:
            return self.predict(spectra)
        return self._chunked(self._run_both, self._checked(spectra))

    def _run_both(self, x: np.ndarray) -> np.ndarray:
        y, sigma = self.session.run([MODEL_OUTPUT, MODEL_SIGMA_OUTPUT], {MODEL_INPUT: x},
                                    self._run_options)
        n = x.shape[0]
        if y.shape != (n, POINTS, 3) or sigma.shape[:2] != (n, POINTS):
            raise ModelContractError(f'{self.path.name}: output shapes {list(y.shape)} and '
                                     f'{list(sigma.shape)} for a batch of {n}, expected '
                                     f'[{n}, {POINTS}, 3] and [{n}, {POINTS}(, 3)]')
        sigma = sigma.reshape(n, POINTS, self.sigma_columns)
        # a negative sigma is as wrong as a NaN one: it reaches the sink as non-finite
        return np.concatenate([y, np.where(sigma >= 0, sigma, np.nan)], axis=-1)

    def _run(self, x: np.ndarray) -> np.ndarray:
        y = self.session.run(self._output_names, {MODEL_INPUT: x}, self._run_options)[0]
        if y.shape != (x.shape[0], POINTS, 3):
            n = x.shape[0]
            raise ModelContractError(f'{self.path.name}: output shape {list(y.shape)} for a '
                                     f'batch of {n}, expected [{n}, {POINTS}, 3]')
        return y

    def warmup(self, batch_sizes=(1, 2, 4, 8, 16), value: float = 1000.0,
               repeats: int = 1) -> dict[int, float]:
        """Run each batch size so the first real frames see no allocation stalls.

        Returns the seconds of the fastest of ``repeats`` timed calls per batch size (after
        one untimed call), which seed the node's cost model (:mod:`edgefbg_ros.runtime.cost`).
        A call that fails raises :class:`ModelContractError` naming the batch size.
        """
        costs = {}
        for n in batch_sizes:
            x = np.full((n, SPECTRA_PER_SAMPLE, BINS), value, np.float32)
            times = []
            for _ in range(1 + max(0, int(repeats))):
                t0 = time.perf_counter()
                try:
                    self.predict_packed(x)
                except ModelContractError:
                    raise
                except Exception as exc:  # onnxruntime raises its own exception types
                    text = ' '.join(str(exc).split())
                    raise self._fail(f'fails when run on a batch of {n}: '
                                     f'{type(exc).__name__}: {text}') from None
                times.append(time.perf_counter() - t0)
            costs[int(n)] = min(times[1:]) if len(times) > 1 else times[0]
        return costs

    def describe(self) -> dict[str, str]:
        """Key facts for logs and diagnostics: id, providers and the metadata strings."""
        return {'model_id': self.model_id, 'providers': ','.join(self.providers),
                'path': str(self.path), **self.metadata}
