"""Running a model of the recent past: its recurrent state along a stream or along recordings.

A model with a recurrent state (docs/design.md §4: inputs ``state_<name>`` fed back from its
outputs ``state_<name>_out``, listed in ``edgefbg.state``) computes each frame's shape from the
frame and the state the previous frame left. Such a model must run frame by frame in stamp
order, starting from zeros at the start and after a gap: a stamp step longer than the
smallest ``reset_after_ms`` of its states, or one that does not increase (a replay looping, a
restarted driver), :func:`~edgefbg_ros.runtime.runs.is_gap`. Training cuts its recordings at
the same frames (:mod:`edgefbg_ros.runtime.runs`), so the state a frame sees here is the one it
saw in training.

- :class:`StreamStepper` runs the one stream of the inference node: the batch runner hands it
  each call's frames with their stamps, it runs them one by one (batches of 1) and keeps the
  state for the next call.
- :func:`run_recordings` runs the recordings of a data set (``edgefbg evaluate``,
  :meth:`~edgefbg_ros.runtime.onnx_model.ShapeModel.predict_recordings`): every recording is
  cut into runs by the same rule, and step ``t`` runs the ``t``-th frame of every run still
  going as one batch, so a test set of many recordings takes about as many calls as its
  longest run has frames, not one per sample; :func:`step_recordings` is the same schedule
  for any step function (the torch graph of ``calibrate``, the feature output of
  ``uncertainty``).

A state that comes back non-finite would poison every later frame of its stream until the
next gap (a robot's stream may have none for hours): the next frame starts from zeros instead,
in both. The model is any object with ``states`` (each with ``name`` and ``reset_after_ms``),
``zero_states(n)``, ``step_packed(spectra, states)`` and ``sigma_columns``, such as
:class:`~edgefbg_ros.runtime.onnx_model.ShapeModel`. No ROS here.
"""

from __future__ import annotations

import numpy as np

from edgefbg_ros.contract import POINTS
from edgefbg_ros.runtime.runs import is_gap, recording_runs

WARMUP_STEP_NS = 1_000_000
"""Stamp step of the constant frames :meth:`StreamStepper.warmup` runs (1 ms)."""


def reset_after_ms(model) -> float:
    """The gap (ms) after which ``model``'s state starts again: its states' smallest."""
    if not model.states:
        raise ValueError('the model has no recurrent state (docs/design.md §4)')
    return min(st.reset_after_ms for st in model.states)


def _finite_rows(states: dict[str, np.ndarray]) -> np.ndarray:
    """Per sample: whether every state of it is finite."""
    ok = None
    for value in states.values():
        row = np.isfinite(value.reshape(len(value), -1)).all(axis=1)
        ok = row if ok is None else ok & row
    return ok


class StreamStepper:
    """Runs a model with a state on one stream, frame by frame, keeping the state across calls.

    ``stepper(spectra [n, 3, 125], stamps_ns [n]) -> packed [n, 21, 3 + c]``: the frames of one
    batch-runner call, in stamp order; each runs as a batch of 1 on the state the frame before
    it left (module docstring). :attr:`takes_stamps` tells the
    :class:`~edgefbg_ros.runtime.batching.BatchRunner` to pass the stamps. ``resets`` counts
    the frames that started from zeros: the stream's first (and the first after
    :meth:`reset`), each one after a gap, each one after a non-finite state; ``resets``: the
    count to start from (a model switch carries the node's count on).
    """

    takes_stamps = True

    def __init__(self, model, resets: int = 0) -> None:
        self.model = model
        self.reset_after_ms = reset_after_ms(model)
        self.resets = int(resets)
        self.states: dict[str, np.ndarray] | None = None
        """The state the newest frame left, ``[1, *shape]`` each; None: the next starts anew."""
        self.newest_ns: int | None = None

    def reset(self, counts: bool = False) -> None:
        """Start the state from zeros at the next frame, as at start-up.

        ``counts``: zero ``resets`` too (the node's ``~/reset``, docs/design.md §3).
        """
        self.states = self.newest_ns = None
        if counts:
            self.resets = 0

    def __call__(self, spectra: np.ndarray, stamps_ns) -> np.ndarray:
        """The packed predictions of ``spectra`` ``[n, 3, 125]``, run one by one.

        In the order given, the stream's stamp order; ``stamps_ns`` ``[n]`` decides the resets.
        """
        x = np.asarray(spectra, np.float32)
        stamps = np.asarray(stamps_ns, np.int64).reshape(-1)
        if len(x) != len(stamps):
            raise ValueError(f'{len(x)} frames but {len(stamps)} stamps')
        out = np.empty((len(x), POINTS, 3 + self.model.sigma_columns), np.float32)
        for k, stamp in enumerate(stamps):
            if self.states is None or is_gap(stamp - self.newest_ns, self.reset_after_ms):
                self.states = self.model.zero_states(1)
                self.resets += 1
            out[k:k + 1], states = self.model.step_packed(x[k:k + 1], self.states)
            self.states = states if _finite_rows(states).all() else None
            self.newest_ns = int(stamp)
        return out

    def warmup(self, batch_sizes=(1, 2, 4, 8, 16), value: float = 1000.0,
               repeats: int = 1) -> dict[int, float]:
        """Seconds of a call over each batch size, frame by frame as the node runs them.

        What seeds the batch runner's cost model for this predictor (a call over ``n`` frames
        is ``n`` model calls here, not one); the model's own warm-up rules apply
        (:meth:`~edgefbg_ros.runtime.onnx_model.ShapeModel.warmup`). Constant frames
        :data:`WARMUP_STEP_NS` apart; afterwards the stepper is as before the first frame and
        its count as it was.
        """
        resets = self.resets

        def run(x: np.ndarray) -> np.ndarray:
            start = self.newest_ns or 0
            return self(x, start + WARMUP_STEP_NS * np.arange(1, len(x) + 1, dtype=np.int64))
        try:
            return self.model.warmup(batch_sizes, value, repeats, run=run)
        finally:
            self.reset()
            self.resets = resets


def run_recordings(model, spectra: np.ndarray, recording, stamp_ns,
                   chunk: int | None = None) -> np.ndarray:
    """Packed predictions ``[N, 21, 3 + c]`` of ``model`` over whole recordings (module doc).

    ``spectra`` ``[N, 3, 125]``; ``recording``: ``[N]`` or ``[N, k]`` integer ids;
    ``stamp_ns``: ``[N]``. Each recording runs in stamp order, cut into runs where its state
    starts again (:func:`~edgefbg_ros.runtime.runs.recording_runs`), each run from zeros;
    step ``t`` is one call over the ``t``-th frame of every run that long (at most ``chunk``
    samples per call). The result is in the caller's sample order.
    """
    return step_recordings(model.step_packed, model.zero_states, spectra, recording, stamp_ns,
                           reset_after_ms(model), chunk,
                           out_shape=(POINTS, 3 + model.sigma_columns))


def step_recordings(step, zero_states, spectra: np.ndarray, recording, stamp_ns,
                    reset_ms: float, chunk: int | None = None,
                    out_shape: tuple[int, ...] | None = None) -> np.ndarray:
    """:func:`run_recordings` for any step function: its outputs ``[N, ...]``, caller's order.

    ``step(spectra [n, 3, 125], states) -> (out [n, ...], next states)`` and
    ``zero_states(n)`` are a model's (:meth:`ShapeModel.step_packed`) or another runner of the
    same graph: the verbs that rewrite a file run its graph in torch, or with an extra output,
    along recordings exactly as ``evaluate`` and the node do (``edgefbg calibrate``,
    ``edgefbg uncertainty``). ``out_shape``: the shape of one sample's output (None: the first
    call's).
    """
    x = np.asarray(spectra, np.float32)
    stamps = np.asarray(stamp_ns, np.int64).reshape(-1)
    ids = np.asarray(recording)
    if not len(x) == len(stamps) == len(ids):
        raise ValueError(f'{len(x)} samples, {len(ids)} recording ids and {len(stamps)} stamps')
    out = None if out_shape is None else np.empty((len(x), *out_shape), np.float32)
    runs = sorted(recording_runs(ids, stamps, reset_ms), key=len, reverse=True)
    if not runs:
        return np.empty((0, *(out_shape or ())), np.float32) if out is None else out
    # longest first: the runs still going at step t are the first alive(t) of them
    lengths = np.array([len(r) for r in runs])
    order = np.concatenate(runs)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    states = zero_states(len(runs))
    chunk = int(chunk or len(runs))
    for t in range(int(lengths[0])):
        alive = int(np.searchsorted(-lengths, -t, side='left'))
        idx = order[starts[:alive] + t]
        for a in range(0, alive, chunk):
            b = min(alive, a + chunk)
            got, nxt = step(x[idx[a:b]], {k: v[a:b] for k, v in states.items()})
            if out is None:
                out = np.empty((len(x), *got.shape[1:]), np.float32)
            out[idx[a:b]] = got
            bad = ~_finite_rows(nxt)
            for k, v in nxt.items():
                states[k][a:b] = np.where(bad.reshape(-1, *[1] * (v.ndim - 1)), 0.0, v)
    return out
