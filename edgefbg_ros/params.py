"""Documented, validated configuration fields: one helper for every configuration, ROS or not.

A configuration is a dataclass whose fields carry :func:`doc` as their ``metadata``: the
field's description (``'doc'``: for a node's parameter, what ``ros2 param describe`` shows),
its rule, bounds (``gt``/``ge``/``le``/``lt``) or ``choices``, which the description
repeats, and for a node's parameter whether it is ``live`` (the running node takes a new value
at once; every other parameter is read-only, set at start). The dataclass checks itself with
:func:`check_fields` (from ``__post_init__`` or a ``validate`` method) and writes by hand only
the rules one field cannot state on its own (one field against another, a regular expression
that must compile). A refused value raises
:class:`~edgefbg_ros.errors.ParameterError` (a ``ConfigError``, a ``ValueError``) whose one
line names the field and the rule.

:func:`edgefbg_ros.nodes.common.declare_config` declares a node's fields as ROS parameters;
this module imports only the standard library and :mod:`edgefbg_ros.errors`, so the ROS-free
cores (recorder, player, viewer, training, twin) use the same helper without rclpy.
"""

from __future__ import annotations

import dataclasses
import operator
from collections.abc import Iterable, Mapping

from edgefbg_ros.errors import ParameterError

_BOUNDS = (('gt', operator.gt), ('ge', operator.ge), ('lt', operator.lt), ('le', operator.le))
_SYMBOLS = {'gt': '>', 'ge': '>=', 'lt': '<', 'le': '<='}


def doc(text: str, *, gt: float | None = None, ge: float | None = None,
        le: float | None = None, lt: float | None = None,
        choices: Iterable | None = None, live: bool = False) -> dict:
    """Field metadata: ``doc`` (the description, its rule appended in brackets) and the rule.

    ``gt``/``ge``: the value must be > or >= this; ``le``/``lt``: <= or < this; ``choices``:
    one of these. At most one lower and one upper bound, and no bounds beside ``choices``.
    ``live``: a node's parameter that the running node takes at once (``ros2 param set``,
    :func:`edgefbg_ros.nodes.common.declare_config`); without it the parameter is read-only.
    """
    rules = {k: v for k, v in (('gt', gt), ('ge', ge), ('lt', lt), ('le', le)) if v is not None}
    if (gt is not None and ge is not None) or (le is not None and lt is not None) \
            or (rules and choices is not None):
        raise TypeError('doc(): one lower bound (gt or ge), one upper (le or lt), or choices')
    if choices is not None:
        rules['choices'] = tuple(choices)
    shown = rule_text(rules)
    meta = {'doc': f'{text} [{shown}]' if shown else text, **rules}
    return {**meta, 'live': True} if live else meta


def rule_text(meta: Mapping) -> str:
    """A field's rule in words: ``>= 1``, ``in [0, 1)``, ``one of a, b``; '' when it has none."""
    if 'choices' in meta:
        return 'one of ' + ', '.join(map(str, meta['choices']))
    low = next((k for k in ('gt', 'ge') if k in meta), None)
    high = next((k for k in ('lt', 'le') if k in meta), None)
    if low and high:
        return (f"in {'(' if low == 'gt' else '['}{meta[low]}, "
                f"{meta[high]}{')' if high == 'lt' else ']'}")
    bound = low or high
    return f'{_SYMBOLS[bound]} {meta[bound]}' if bound else ''


def field_problem(value, meta: Mapping) -> str | None:
    """What is wrong with ``value`` under the rule of ``meta`` (``'>= 1, got 0'``), or None."""
    rule = rule_text(meta)
    if not rule:
        return None
    if 'choices' in meta:
        ok = value in meta['choices']
    else:
        try:
            ok = all(test(value, meta[key]) for key, test in _BOUNDS if key in meta)
        except TypeError:
            return f'a number {rule}, got {value!r}'
    return None if ok else f'{rule}, got {value!r}'


def check_fields(config, *, named: str = "parameter '{}'") -> None:
    """Raise :class:`ParameterError` for the first field of ``config`` that breaks its rule.

    ``named`` formats the field's name at the head of the message: by default a node's
    parameter (``parameter 'rate_hz' must be > 0.0, got 0.0``); ``'{}'`` or ``'optim.{}'``
    name a key of a YAML configuration (``optim.lr must be > 0, got 0.0``). NaN breaks every
    bound.
    """
    for f in dataclasses.fields(config):
        problem = field_problem(getattr(config, f.name), f.metadata)
        if problem:
            raise ParameterError(f'{named.format(f.name)} must be {problem}')
