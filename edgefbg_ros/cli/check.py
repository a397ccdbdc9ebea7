"""``edgefbg check dataset|model|bag PATH...``: check files against their contracts.

The rules are those of docs/design.md §4–§6 (§9). Run it on a recording before training on
it, on a model before shipping it. Prints ``ok PATH`` or one ``PATH: violation`` line per
broken rule; exits 0 when every file honours the contract, 1 otherwise (2 for a bad command
line).
"""

from __future__ import annotations

import argparse

from edgefbg_ros.checks.files import Kind, check


def add_parser(subparsers) -> None:
    """Register the ``check`` verb."""
    p = subparsers.add_parser('check', help='check a data set, model or bag against its contract',
                              description=__doc__.split('\n\n')[0])
    p.add_argument('kind', choices=[k.value for k in Kind])
    p.add_argument('paths', nargs='+', metavar='PATH')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check each path; one line per violation."""
    failed = False
    for path in args.paths:
        violations = check(args.kind, path)
        if not violations:
            print(f'ok  {path}: honours the {args.kind} contract')
        for v in violations:
            print(f'VIOLATION  {v}' if v.startswith(str(path)) else f'VIOLATION  {path}: {v}')
        failed |= bool(violations)
    return 1 if failed else 0
