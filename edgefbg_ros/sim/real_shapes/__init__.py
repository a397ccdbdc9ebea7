"""Real measured fiber shapes shipped with the package (see README.md here for source and licence).

The recordings are addressed by name (``1606_3min_first``, ``1606_3min_second``) so that the
simulator's real-shape mode works from a fresh clone or an installed package alike.
"""

from __future__ import annotations

from pathlib import Path

DIRECTORY = Path(__file__).resolve().parent
RECORDINGS = ('1606_3min_first', '1606_3min_second')


def recording_path(name: str) -> Path:
    """The ``label.txt.gz`` of the shipped recording ``name``; KeyError names the known ones."""
    if name not in RECORDINGS:
        known = ', '.join(RECORDINGS)
        raise KeyError(f'no shipped real-shape recording {name!r} (known: {known})')
    return DIRECTORY / name / 'label.txt.gz'
