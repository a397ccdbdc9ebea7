"""New twin recordings for every training epoch (issue 13 item 1: ``edgefbg train --data sim:``).

The twin simulates ~6x faster than the paper CNN trains on this machine's 2 cores, and the
error on never-seen sessions is set by how much motion training has seen (models/README.md),
so an epoch may as well train on recordings nobody has seen before: epoch ``e`` simulates
``sessions`` recordings of each of ``setups`` setups with the session seed ``seed + e - 1``.
The setups are the same in every epoch (they are seeded by the preset's ``hardware_seed``
and their index, ``sessions.draw_setup``), the motion, drifts and noise are new. Held-out
data stay held out by their seeds: validation and test recordings must be simulated with a
seed outside ``seeds(epochs)`` (``check_held_out``).
"""

from __future__ import annotations

from dataclasses import dataclass

from edgefbg_ros.data.npz import Dataset, dataset_from_arrays
from edgefbg_ros.sim.simulate import simulate_dataset

SIM_PREFIX = 'sim:'
"""``--data sim:PRESET`` selects this source."""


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

    def seeds(self, epochs: int) -> range:
        """The session seeds of epochs 1..``epochs``."""
        return range(self.seed, self.seed + epochs)

    def __call__(self, epoch: int) -> Dataset:
        if epoch < 1:
            raise ValueError(f'epochs count from 1, got {epoch}')
        arrays = simulate_dataset(self.preset, sessions=self.sessions, seconds=self.seconds,
                                  seed=self.seed + epoch - 1, setups=self.setups)
        return dataset_from_arrays(arrays, source=f'{SIM_PREFIX}{self.preset} epoch {epoch}')

    def check_held_out(self, held_out: Dataset, epochs: int, what: str = 'validation') -> None:
        """ValueError when ``held_out`` was simulated with a seed that training will draw."""
        seed = held_out.meta.get('seed')
        if held_out.meta.get('preset') and seed is not None and int(seed) in self.seeds(epochs):
            raise ValueError(f'the {what} data were simulated with seed {seed}, one of the '
                             f'training seeds {self.seed}..{self.seed + epochs - 1} of '
                             f'{SIM_PREFIX}{self.preset}: simulate them with another seed')
