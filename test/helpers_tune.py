"""Tiny data, a narrow search space and CLI helpers for the tuning tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import optuna
import yaml
from helpers_learn import synthetic_dataset

from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.learn.train_config import preset, save_config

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


_BARRIER = """
import os, sys, time
from pathlib import Path

{imports}

ready, n = Path(sys.argv[1]), int(sys.argv[2])
(ready / str(os.getpid())).touch()
while len(list(ready.iterdir())) < n:
    time.sleep(0.001)
args = sys.argv[3:]
{body}
"""


def python_at_once(imports: str, body: str, ready: Path, n: int, *args) -> list[str]:
    """A ``python -c`` command line: ``imports``, then wait for ``n`` peers, then ``body``.

    Each process announces itself in ``ready`` once its imports are done and waits until all
    ``n`` have, so that ``body`` (which sees ``args`` as strings) starts in all of them within
    milliseconds.
    """
    ready.mkdir(parents=True, exist_ok=True)
    code = _BARRIER.format(imports=imports, body=body)
    return [sys.executable, '-c', code, str(ready), str(n), *map(str, args)]


def at_once(cmd: list[str], ready: Path, n: int) -> list[str]:
    """``cmd`` (an ``edgefbg`` command line) started together with ``n - 1`` others."""
    return python_at_once('import edgefbg_ros.cli.tune\nfrom edgefbg_ros.cli import main',
                          'sys.exit(main(args))', ready, n, *cmd[1:])


_JOIN = """
storage, run_dir = args
opts = TuneOptions(stage='layers', data=[], run_dir=Path(run_dir), storage=storage,
                   study=JOINED_STUDY)
join_studies(opts, JOINED_DATA)
"""
JOINED_STUDY, JOINED_DATA = 'at-once', 'one data hash'


def join_at_once(storage: str, run_dir: Path, ready: Path, n: int) -> list[str]:
    """A worker's set-up alone (``tune_plan.join_studies``: storage, study, its attributes, the
    reference trial) for study ``JOINED_STUDY``, started together with ``n - 1`` others."""
    imports = ('from edgefbg_ros.tune.plan import TuneOptions, join_studies\n'
               f'JOINED_STUDY, JOINED_DATA = {JOINED_STUDY!r}, {JOINED_DATA!r}')
    return python_at_once(imports, _JOIN, ready, n, storage, run_dir)


def assert_joined_once(storage) -> None:
    """The study of :func:`join_at_once` exists once, set up once, with one reference trial."""
    assert [s.study_name for s in optuna.get_all_study_summaries(storage)] == [JOINED_STUDY]
    study = optuna.load_study(study_name=JOINED_STUDY, storage=storage)
    assert study.user_attrs['edgefbg.data_hash'] == JOINED_DATA
    assert [t.user_attrs.get('reference') for t in study.trials] == ['paper CNN']


def run_all(cmds: list[list[str]], logs: Path, timeout: float = 280) -> None:
    """Run ``cmds`` concurrently; assert that each exits 0 (its log tail if not)."""
    procs = [popen(cmd, logs / f'p{i}.log') for i, cmd in enumerate(cmds)]
    for i, p in enumerate(procs):
        assert p.wait(timeout=timeout) == 0, (logs / f'p{i}.log').read_text()[-3000:]


def popen(cmd: list[str], log: Path) -> subprocess.Popen:
    """Start ``cmd`` with stdout/stderr to ``log`` (one core per worker)."""
    env = dict(os.environ, OMP_NUM_THREADS='1', MKL_NUM_THREADS='1')
    return subprocess.Popen(cmd, stdout=open(log, 'w'), stderr=subprocess.STDOUT, env=env)


def kill_inside_a_trial(victim: subprocess.Popen, wait_mid_trial, holds_a_trial,
                        tries: int = 5) -> None:
    """SIGKILL ``victim`` while it holds a RUNNING trial.

    ``wait_mid_trial()`` returns once the study shows the victim inside a trial;
    ``holds_a_trial()`` says whether it still does. Between that look and the signal the victim
    may end its trial (pruned or complete) and sit between two trials, leaving nothing RUNNING
    (clean-clone CI runs did, on PostgreSQL and on SQLite): it is frozen with SIGSTOP first, so
    the state read is the state it dies in, and let go to try again if its trial has ended.
    """
    for _ in range(tries):
        wait_mid_trial()
        victim.send_signal(signal.SIGSTOP)
        if holds_a_trial():
            victim.send_signal(signal.SIGKILL)
            return
        victim.send_signal(signal.SIGCONT)
    raise AssertionError(f'the victim was never caught inside a trial in {tries} tries')
