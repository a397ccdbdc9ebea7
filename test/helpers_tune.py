"""Tiny data, a narrow search space and CLI helpers for the tuning tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml
from helpers_learn import synthetic_dataset

from edgefbg_ros.data.dataset import save_dataset
from edgefbg_ros.learn.config import preset, save_config

NARROW_SPACE = {'kernel': [2, 5], 'channels': [8, 16, 8], 'lr': [0.01, 0.001],
                'layer_optimizers': ['adamw']}
"""Table A1 with narrow layers so that CI trials take a second or two."""


def tiny_inputs(root: Path, n: int = 400, sessions: int = 8, padding: str = 'same',
                batch_size: int = 64) -> dict[str, Path]:
    """``data.npz``, a tiny base config and the narrow space under ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    data = root / 'data.npz'
    if not data.exists():
        save_dataset(data, synthetic_dataset(n=n, sessions=sessions, seed=1))
    cfg = preset('tiny')
    cfg.batch_size, cfg.threads = batch_size, 1
    cfg.arch.conv_padding = cfg.arch.pool_padding = padding
    for layer in cfg.arch.conv:
        layer.kernel = 3                    # the tiny preset's kernel 5 does not fit 'valid'
    base = save_config(cfg, root / f'base_{padding}.yaml')
    space = root / 'space.yaml'
    space.write_text(yaml.safe_dump(NARROW_SPACE))
    return {'data': data, 'base': base, 'space': space}


def edgefbg(*args: str) -> list[str]:
    """The command line of the venv's ``edgefbg`` with ``args``."""
    return [str(Path(sys.executable).with_name('edgefbg')), *map(str, args)]


def tune_cmd(paths: dict[str, Path], out: Path, *extra: str) -> list[str]:
    """``edgefbg tune --stage layers`` on the tiny inputs, no reference trial, no bar."""
    return edgefbg('tune', '--stage', 'layers', '--data', paths['data'], '-o', out,
                   '--from-config', paths['base'], '--space', paths['space'], '--no-reference',
                   '--max-epochs', '3', '--threads', '1', '--no-progress', *extra)


def popen(cmd: list[str], log: Path) -> subprocess.Popen:
    """Start ``cmd`` with stdout/stderr to ``log`` (one core per worker)."""
    env = dict(os.environ, OMP_NUM_THREADS='1', MKL_NUM_THREADS='1')
    return subprocess.Popen(cmd, stdout=open(log, 'w'), stderr=subprocess.STDOUT, env=env)
