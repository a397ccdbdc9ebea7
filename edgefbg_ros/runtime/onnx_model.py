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

A model of the recent past with a recurrent state (docs/design.md §4: inputs ``state_<name>``
fed back from outputs ``state_<name>_out``, listed in ``edgefbg.state``) is read into
:attr:`ShapeModel.states`. :meth:`ShapeModel.step_packed` runs one frame per sample with the
states given; :meth:`ShapeModel.predict` and :meth:`ShapeModel.predict_packed` run every
sample from zero states, as after a reset (the load-time probe and the warm-up), and
:meth:`ShapeModel.predict_recordings` runs whole recordings frame by frame in stamp order
(:mod:`edgefbg_ros.runtime.recurrent`, which the node's stream stepper shares).
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from edgefbg_ros.checks.model_file import (
    WAVELENGTH_TOL_NM,
    declared_states,
    io_violations,
    metadata_violations,
)
from edgefbg_ros.contract import (
    BINS,
    METADATA_PREFIX,
    MODEL_INPUT,
    MODEL_OUTPUT,
    MODEL_SIGMA_OUTPUT,
    MODEL_STATE_OUTPUT_SUFFIX,
    POINTS,
    SPECTRA_PER_SAMPLE,
)
from edgefbg_ros.errors import ModelContractError  # noqa: F401 (re-exported)
from edgefbg_ros.runtime.recurrent import run_recordings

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


@dataclass(frozen=True)
class StateSpec:
    """One recurrent state of a model of the recent past (docs/design.md §4).

    ``name``: the input (``state_<name>``; the output is ``name + '_out'``); ``shape``: its
    dimensions after the batch (fixed ints); ``reset_after_ms``: a stamp step longer than this
    starts the state again from zeros.
    """

    name: str
    shape: tuple[int, ...]
    reset_after_ms: float

    @property
    def output(self) -> str:
        """The output that gives the next frame's value of this state."""
        return self.name + MODEL_STATE_OUTPUT_SUFFIX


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
        self.states = self._read_states()
        """The recurrent states, in ``edgefbg.state``'s order; empty for a model without."""
        self._step_outputs = [MODEL_OUTPUT, *([MODEL_SIGMA_OUTPUT] if sigma else []),
                              *(st.output for st in self.states)]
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
        problems = io_violations(self.session.get_inputs(), self.session.get_outputs(),
                                 self.session.get_modelmeta().custom_metadata_map)
        if problems:
            raise self._fail('; '.join(problems))

    def _validate_metadata(self) -> None:
        raw = self.session.get_modelmeta().custom_metadata_map
        problems = metadata_violations(raw)
        if problems:
            raise self._fail('; '.join(problems))

    def _read_states(self) -> list[StateSpec]:
        """The states of ``edgefbg.state`` with their shapes from the graph (already checked)."""
        listed = declared_states(self.session.get_modelmeta().custom_metadata_map)[0]
        inputs = {i.name: i for i in self.session.get_inputs()}
        return [StateSpec(name, tuple(int(d) for d in inputs[name].shape[1:]), float(ms))
                for name, ms in listed.items()]

    @property
    def is_stateful(self) -> bool:
        """Whether the model has a recurrent state (docs/design.md §4)."""
        return bool(self.states)

    def zero_states(self, n: int) -> dict[str, np.ndarray]:
        """Every state of ``n`` samples at zero: how a stream starts, and after a reset."""
        return {st.name: np.zeros((int(n), *st.shape), np.float32) for st in self.states}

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

        Any N: more than `PREDICT_CHUNK` samples run in chunks of that size. A model with a
        state runs each sample from zero states, as after a reset (:meth:`predict_recordings`
        carries the state along a recording).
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
        points alone, as :meth:`predict`; a model with a state runs each sample from zero
        states, as :meth:`predict` does.
        """
        if not self.has_sigma:
            return self.predict(spectra)
        return self._chunked(self._run_both, self._checked(spectra))

    def step_packed(self, spectra: np.ndarray, states: dict[str, np.ndarray]
                    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """One frame of each of ``n`` streams: ``(packed [n, 21, 3 + c], next states)``.

        ``spectra`` ``[n, 3, 125]`` counts; ``states``: each state's ``[n, *shape]`` (e.g.
        :meth:`zero_states`); the next states are the ``<name>_out`` outputs of this one call.
        The points and sigmas are packed as :meth:`predict_packed` packs them (a negative sigma
        is NaN). What the stream stepper and :meth:`predict_recordings` call
        (:mod:`edgefbg_ros.runtime.recurrent`, docs/design.md §4).
        """
        x = self._checked(spectra)
        missing = [st.name for st in self.states if st.name not in states]
        if missing:
            raise ValueError(f'{self.path.name}: step_packed needs the states {missing}')
        feeds = {MODEL_INPUT: x, **{st.name: np.ascontiguousarray(states[st.name], np.float32)
                                    for st in self.states}}
        got = self.session.run(self._step_outputs, feeds, self._run_options)
        sigma = got[1] if self.has_sigma else None
        nxt = {st.name: v for st, v in zip(self.states, got[len(got) - len(self.states):])}
        return self._packed(got[0], sigma, len(x)), nxt

    def _feeds(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The inputs of one call on ``x``: the spectra and, for a state model, zero states."""
        return {MODEL_INPUT: x, **self.zero_states(len(x))}

    def _run_both(self, x: np.ndarray) -> np.ndarray:
        y, sigma = self.session.run([MODEL_OUTPUT, MODEL_SIGMA_OUTPUT], self._feeds(x),
                                    self._run_options)
        return self._packed(y, sigma, x.shape[0])

    def _packed(self, y: np.ndarray, sigma: np.ndarray | None, n: int) -> np.ndarray:
        """Points ``y`` of ``n`` samples checked, with their sigmas after them (if any)."""
        if y.shape != (n, POINTS, 3) or (sigma is not None and sigma.shape[:2] != (n, POINTS)):
            got = ' and '.join(str(list(a.shape)) for a in (y, sigma) if a is not None)
            want = f'[{n}, {POINTS}, 3]' + ('' if sigma is None else f' and [{n}, {POINTS}(, 3)]')
            raise ModelContractError(f'{self.path.name}: output shape {got} for a batch of '
                                     f'{n}, expected {want}')
        if sigma is None:
            return y
        sigma = sigma.reshape(n, POINTS, self.sigma_columns)
        # a negative sigma is as wrong as a NaN one: it reaches the sink as non-finite
        return np.concatenate([y, np.where(sigma >= 0, sigma, np.nan)], axis=-1)

    def _run(self, x: np.ndarray) -> np.ndarray:
        y = self.session.run(self._output_names, self._feeds(x), self._run_options)[0]
        return self._packed(y, None, x.shape[0])

    def predict_recordings(self, spectra: np.ndarray, recording: np.ndarray,
                           stamp_ns: np.ndarray) -> np.ndarray:
        """Packed predictions ``[N, 21, 3 + c]`` of whole recordings, in the caller's order.

        ``recording``: ``[N]`` or ``[N, k]`` integer ids (e.g. sensor, setup, session);
        ``stamp_ns``: ``[N]``. A model without a state is :meth:`predict_packed`. A model with
        one runs each recording frame by frame in stamp order as the node runs a stream,
        starting from zeros at its first frame and after each stamp step longer than the
        smallest ``reset_after_ms`` or not increasing (docs/design.md §4), batched across the
        recordings (:func:`~edgefbg_ros.runtime.recurrent.run_recordings`).
        """
        x = self._checked(spectra)
        if not self.is_stateful:
            return self.predict_packed(x)
        return run_recordings(self, x, recording, stamp_ns, chunk=PREDICT_CHUNK)

    def warmup(self, batch_sizes=(1, 2, 4, 8, 16), value: float = 1000.0,
               repeats: int = 1, run=None) -> dict[int, float]:
        """Run each batch size so the first real frames see no allocation stalls.

        Returns the seconds of the fastest of ``repeats`` timed calls per batch size (after
        one untimed call), which seed the node's cost model (:mod:`edgefbg_ros.runtime.cost`).
        A call that fails raises :class:`ModelContractError` naming the batch size. ``run``:
        what is called on each batch ``[n, 3, 125]`` (default :meth:`predict_packed`, from
        zero states for a model with a state; the node's stream stepper times its own
        frame-by-frame calls, :meth:`~edgefbg_ros.runtime.recurrent.StreamStepper.warmup`).
        """
        run = run or self.predict_packed
        costs = {}
        for n in batch_sizes:
            x = np.full((n, SPECTRA_PER_SAMPLE, BINS), value, np.float32)
            times = []
            for _ in range(1 + max(0, int(repeats))):
                t0 = time.perf_counter()
                try:
                    run(x)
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
