"""New twin recordings for every training epoch (issue 13 item 1: ``edgefbg train --data sim:``).

The twin simulates several times faster than the paper CNN trains on a 2-core CPU
(benchmarks/bench_sim.py against benchmarks/bench_train.py), and the
error on never-seen sessions is set by how much motion training has seen (models/README.md),
so an epoch may as well train on recordings nobody has seen before: epoch ``e`` simulates
``sessions`` recordings of each of ``setups`` setups with the session seed ``seed + e - 1``.
The setups are the same in every epoch (they are seeded by the preset's ``hardware_seed``
and their index, ``sessions.draw_setup``), the motion, drifts and noise are new. Held-out
data stay held out by their seeds: validation and test recordings must be simulated with a
seed outside ``seeds(epochs)`` (``check_held_out``).

With ``new_setups`` (domain randomization of the lab day) every epoch also draws setups no
epoch drew before: epoch ``e`` simulates setup indices ``first_setup + (e - 1) * setups ..``,
so training never meets the same fiber routing and connectors twice and a held-out setup is
one more draw of the same distribution; held-out data must then lie outside the indices
training draws (``check_held_out`` refuses them too). ``known_setups`` adds new recordings of
setups ``0 .. known_setups - 1`` to every such epoch: a model continued from one trained on
those setups then learns new days without forgetting them (a continuation on new setups alone
raised the error on the shipped model's own setups markedly: a5602fb, 2026-12-17;
docs/experiments/). Those setups are shared like fixed ones.

``mix`` names more presets whose recordings of the same draws (setups and session seeds) join
every epoch: ``paper`` with ``mix=('smooth',)`` trains on both shape priors at once, so a model
continued on one does not forget the other (a continuation on the realistic prior alone lost
the smooth prior's figures: docs/experiments/2026-12-25-recent-past-on-realistic-motion.md).
The same setup and seed give the same session ids and stamps in every preset, so the ``m``-th
mixed preset's session ids are offset by ``m x MIX_SESSION_OFFSET``: each recording stays its
own, which a model of the recent past is run along (docs/design.md §4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from edgefbg_ros.data.dataset.arrays import Dataset, concat_datasets, dataset_from_arrays
from edgefbg_ros.errors import ConfigError, DatasetError
from edgefbg_ros.sim.fitted_fiber import fiber_digest, is_fiber_file, source_config
from edgefbg_ros.sim.simulate import simulate_dataset

SIM_PREFIX = 'sim:'
"""``--data sim:PRESET`` selects this source."""
SHAPE_PRIOR_VERSION = 2
"""``shape_prior`` of a stream's description: 2 since the ``paper`` preset took the realistic
shape prior (2026-12-24); a description without it (1) was written while ``paper`` was today's
``smooth``, and `EpochRecordings.described` reads it as that."""
SETUPS_PER_SENSOR = 'sensor.setups_per_sensor'
"""The setting that bounds the setup indices of a ``new_setups`` stream (`max_epochs`)."""
MIX_SESSION_OFFSET = 1 << 28
"""Session-id offset of each ``mix`` preset."""
MIX_PRESETS = 7
"""The most ``mix`` presets whose offsets int32 session ids hold."""


@dataclass(frozen=True)
class EpochRecordings:
    """``source(epoch) -> Dataset``: new recordings of the same setups for each epoch."""

    preset: str = 'paper'
    sessions: int = 40
    """Recordings per setup and epoch."""
    setups: int = 24
    seconds: float = 0.55
    """Seconds per recording (a shape decorrelates in ~1 s: many short ones cover more)."""
    seed: int = 1000
    """Session seed of epoch 1; epoch e uses ``seed + e - 1``."""
    first_setup: int = 0
    """Index of the first setup (of epoch 1 with ``new_setups``)."""
    new_setups: bool = False
    """Draw ``setups`` setups never drawn before in every epoch (see the module docstring)."""
    known_setups: int = 0
    """With ``new_setups``: also draw ``sessions`` new recordings of each of setups
    ``0 .. known_setups - 1`` in every epoch (``first_setup`` must lie above them)."""
    overrides: tuple[tuple[str, object], ...] = ()
    """``(section.field, value)`` settings on top of the preset (``simulate --set``), e.g. a
    heavier-tailed motion prior for training than the one held-out data are simulated with."""
    mix: tuple[str, ...] = ()
    """More presets (or fitted fibers) whose recordings of the same setups and seeds join every
    epoch, with the same ``overrides`` (see the module docstring)."""
    with_data: Dataset | None = field(default=None, compare=False, repr=False)
    """Recorded samples that join every epoch's simulated ones: a user's own recordings beside
    the twin of their fiber (``train --data sim:FIBER.yaml DATA...``, docs/design.md §5a)."""

    def __post_init__(self):
        for preset in self.presets:
            source_config(preset, **dict(self.overrides))
        if len(set(self.presets)) < len(self.presets):
            raise ConfigError(f'mix {list(self.mix)} repeats a preset of {list(self.presets)}')
        if len(self.mix) > MIX_PRESETS:
            raise ConfigError(f'mix takes at most {MIX_PRESETS} presets (their session-id '
                              f'offsets fill int32), got {len(self.mix)}')
        if self.known_setups < 0:
            raise ConfigError(f'known_setups must be >= 0, got {self.known_setups}')
        if self.known_setups and not self.new_setups:
            raise ConfigError('known_setups mixes fixed setups into new ones: it needs '
                              'new_setups (without it, setups are fixed already)')
        if self.max_epochs() == 0:
            raise ConfigError(f'first_setup {self.first_setup} leaves no room for {self.setups} '
                              f'new setups per epoch ({SETUPS_PER_SENSOR}; raise it with '
                              f'--sim-set {SETUPS_PER_SENSOR}=N: sensor 0\'s setups keep their '
                              'recordings)')
        if self.known_setups > self.first_setup:
            raise ConfigError(f'the known setups 0..{self.known_setups - 1} overlap the new '
                              f'ones from first_setup {self.first_setup}: start the new ones at '
                              f'{self.known_setups} or above')

    @property
    def presets(self) -> tuple[str, ...]:
        """The preset and those of ``mix``: each simulates every draw."""
        return (self.preset, *self.mix)

    def max_epochs(self) -> int | None:
        """How many epochs can draw setups never drawn before; None when unbounded.

        With ``new_setups`` the indices end at ``sensor.setups_per_sensor - 1``.
        """
        if not self.new_setups:
            return None
        stride = source_config(self.preset, **dict(self.overrides))[0].sensor.setups_per_sensor
        return max(0, (stride - self.first_setup) // self.setups)

    def seeds(self, epochs: int) -> range:
        """The session seeds of epochs 1..``epochs``."""
        return range(self.seed, self.seed + epochs)

    def _first_setup(self, epoch: int) -> int:
        """Index of epoch ``epoch``'s first setup."""
        return self.first_setup + (epoch - 1) * self.setups * self.new_setups

    def setup_indices(self, epochs: int) -> range:
        """The setup indices that epochs 1..``epochs`` simulate."""
        return range(self.first_setup, self._first_setup(epochs) + self.setups)

    def describe(self, epochs: int) -> dict:
        """What epochs 1..``epochs`` trained on (``edgefbg.trained_on`` of an exported model)."""
        setups, seeds = self.setup_indices(epochs), self.seeds(epochs)
        return {'source': f'{SIM_PREFIX}{self.preset}', 'shape_prior': SHAPE_PRIOR_VERSION,
                **({'mix': list(self.mix)} if self.mix else {}),
                'sessions_per_setup': self.sessions,
                'seconds': self.seconds, 'setups': [setups.start, setups.stop - 1],
                'new_setups': self.new_setups, 'known_setups': self.known_setups,
                'seeds': [seeds.start, seeds.stop - 1],
                **({'overrides': dict(self.overrides)} if self.overrides else {}),
                **({'with_data': {'samples': len(self.with_data), 'hash': self.with_data.hash}}
                   if self.with_data is not None else {}),
                **({'fitted_fiber_sha256': fiber_digest(self.preset)}
                   if is_fiber_file(self.preset) else {})}

    @classmethod
    def described(cls, desc: dict, seed: int | None = None) -> tuple[EpochRecordings, int]:
        """The stream and epoch count that `describe` wrote.

        ``desc``: ``edgefbg.trained_on``'s ``train_source``; ``seed``: session seeds from
        there instead, where given.
        """
        if not str(desc.get('source', '')).startswith(SIM_PREFIX):
            raise ValueError(f'not a {SIM_PREFIX}PRESET stream: {desc!r}')
        if desc.get('with_data'):
            raise ValueError('the stream was trained with recordings beside it '
                             f'({desc["with_data"]}), which its description cannot rebuild')
        epochs = desc['seeds'][1] - desc['seeds'][0] + 1
        span = desc['setups'][1] - desc['setups'][0] + 1
        preset = desc['source'][len(SIM_PREFIX):]
        if preset == 'paper' and desc.get('shape_prior', 1) < SHAPE_PRIOR_VERSION:
            preset = 'smooth'   # written while `paper` had the smooth prior (`presets`)
        stream = cls(preset, sessions=desc['sessions_per_setup'],
                     setups=span // epochs if desc['new_setups'] else span,
                     seconds=desc['seconds'], seed=desc['seeds'][0] if seed is None else seed,
                     first_setup=desc['setups'][0], new_setups=desc['new_setups'],
                     known_setups=desc.get('known_setups', 0), mix=tuple(desc.get('mix', ())),
                     overrides=tuple(desc.get('overrides', {}).items()))
        return stream, epochs

    def __call__(self, epoch: int) -> Dataset:
        if epoch < 1:
            raise ValueError(f'epochs count from 1, got {epoch}')
        draws = [(self.setups, self._first_setup(epoch))]
        if self.known_setups:
            draws.append((self.known_setups, 0))
        parts = [self._draw(m, epoch, n, first)
                 for m in range(len(self.presets)) for n, first in draws]
        return concat_datasets(parts + ([self.with_data] if self.with_data is not None else []))

    def _draw(self, m: int, epoch: int, setups: int, first: int) -> Dataset:
        """Epoch ``epoch``'s recordings of ``setups`` setups from ``first`` in preset ``m``."""
        preset = self.presets[m]
        arrays = simulate_dataset(preset, sessions=self.sessions, seconds=self.seconds,
                                  seed=self.seed + epoch - 1, setups=setups, first_setup=first,
                                  **dict(self.overrides))
        if m:
            session = np.asarray(arrays['session'], np.int64)
            if session.max(initial=0) >= MIX_SESSION_OFFSET:
                raise ConfigError(f'session ids up to {session.max()} of mix preset {preset} '
                                  f'do not fit below the mix offset {MIX_SESSION_OFFSET} '
                                  '(fewer setups)')
            arrays = {**arrays, 'session': (session + m * MIX_SESSION_OFFSET).astype(np.int32)}
        return dataset_from_arrays(arrays, source=f'{SIM_PREFIX}{preset} epoch {epoch}')

    def check_held_out(self, held_out: Dataset, epochs: int, what: str = 'validation') -> None:
        """DatasetError when ``held_out`` shares a session seed or a drawn setup with training.

        Setups count only with ``new_setups``; fixed and known setups are meant to be shared.
        """
        seed = held_out.meta.get('seed')
        if not held_out.meta.get('preset'):
            return
        if seed is not None and int(seed) in self.seeds(epochs):
            raise DatasetError(f'the {what} data were simulated with seed {seed}, one of the '
                               f'training seeds {self.seed}..{self.seed + epochs - 1} of '
                               f'{SIM_PREFIX}{self.preset}: simulate them with another seed')
        if not self.new_setups:
            return
        drawn = self.setup_indices(epochs)
        shared = sorted(s for s in set(held_out.setup.tolist()) if s in drawn)
        if shared:
            raise DatasetError(f'the {what} data hold setups {shared[:5]}, which training draws '
                               f'(setups {drawn.start}..{drawn.stop - 1} of {SIM_PREFIX}'
                               f'{self.preset} with new setups every epoch): simulate them with '
                               f'--first-setup outside that range')
