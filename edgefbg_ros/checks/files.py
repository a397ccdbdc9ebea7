"""One entry point over the three file contracts: :func:`check` by :class:`Kind`."""

from __future__ import annotations

import enum
from pathlib import Path

from .bag import check_bag
from .dataset import check_dataset
from .model_file import check_model


class Kind(str, enum.Enum):
    """What a checked file is meant to be (docs/design.md §4 model, §5 dataset, §6 bag)."""

    DATASET = 'dataset'
    MODEL = 'model'
    BAG = 'bag'


_CHECKERS = {Kind.DATASET: check_dataset, Kind.MODEL: check_model, Kind.BAG: check_bag}


def check(kind: Kind | str, path: str | Path) -> list[str]:
    """Violations of the contract of ``kind`` by the file or directory at ``path``."""
    return _CHECKERS[Kind(kind)](Path(path))
