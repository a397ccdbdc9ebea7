"""Contract checks for tests: the package's own `edgefbg check` rules, plus the shared referee.

:func:`assert_honours_contract` always runs the package's checker (``edgefbg_ros.checks``,
docs/design.md §9), which is all a user's clone has. Where the project's independent referee
``../shared/checks/contract.py`` lies beside the checkout it runs as well; where it does not, or
``EDGEFBG_NO_SHARED=1`` hides it (CI runs the suite once that way), that extra check is skipped
and counted, and the session summary says how many and why (`conftest.py`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from edgefbg_ros.checks.files import check

REFEREE = Path(__file__).resolve().parents[1].parent / 'shared' / 'checks' / 'contract.py'
HIDE_ENV = 'EDGEFBG_NO_SHARED'
REFEREE_SKIPPED: list[str] = []
"""What each skipped referee run would have checked; reported at the end of the session."""


def referee_available() -> str | None:
    """None when the shared referee can run, else the reason it cannot."""
    if os.environ.get(HIDE_ENV) == '1':
        return f'{HIDE_ENV}=1 hides the shared referee'
    if not REFEREE.is_file():
        return f'{REFEREE} is not beside the checkout (a user clone has no ../shared)'
    return None


def run_referee(kind: str, path: Path, *extra: Path) -> None:
    """Run the shared referee on ``path`` where it exists; record the skip where it does not."""
    if referee_available() is not None:
        REFEREE_SKIPPED.append(f'{kind} {Path(path).name}')
        return
    r = subprocess.run([sys.executable, str(REFEREE), kind, str(path), *map(str, extra)],
                       capture_output=True, text=True)
    assert r.returncode == 0, f'shared referee refuses {path}:\n{r.stdout}{r.stderr}'


def assert_honours_contract(kind: str, path: Path, *extra: Path) -> None:
    """``path`` passes `edgefbg check KIND` (and the shared referee where it exists)."""
    violations = check(kind, path)
    assert not violations, f'{path} breaks the {kind} contract:\n' + '\n'.join(violations)
    run_referee(kind, path, *extra)
