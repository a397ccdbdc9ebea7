"""The README's "What next" commands run as written on a fresh clone.

Every ``edgefbg`` line of the README's code blocks between "## What next" and "## The package"
is run in order, in a scratch directory that sees the clone's ``bags/``, ``models/`` and
``config/`` (the commands write under ``runs/readme/``). Lines that start a long-running node
(``player``, ``infer``, ``viewer``, ``driver``, ``recorder``, ``make``) or name a file a user
brings (``today.npz``, ``today.json``) are not run here; the node tests cover those executables.

The first command runs through the installed ``edgefbg`` console script, in its own process;
the others are split as the shell splits them and passed to that script's entry point,
``edgefbg_ros.cli.main``, in this process (one torch import instead of one per command), with
the working directory and the output checks (exit status 0, no traceback) the same.
"""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from edgefbg_ros.cli import main

REPO = Path(__file__).resolve().parents[2]
README = (REPO / 'README.md').read_text()
SECTION = README.split('## What next', 1)[1].split('## The package', 1)[0]
BLOCKS = re.findall(r'```bash\n(.*?)```', SECTION, re.S)
LINES = [line.split('  #')[0].strip() for block in BLOCKS for line in block.splitlines()]
COMMANDS = [c for c in LINES if c.startswith('edgefbg ') and 'today.npz' not in c
            and 'today.json' not in c]


def test_the_section_has_the_commands_it_documents():
    verbs = {c.split()[1] for c in COMMANDS}
    assert {'check', 'simulate', 'dataset', 'twin', 'train', 'export', 'evaluate',
            'calibrate', 'uncertainty'} <= verbs


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_readme_commands_run_in_order(tmp_path, monkeypatch, capfd):
    for name in ('bags', 'models', 'config'):
        (tmp_path / name).symlink_to(REPO / name)
    env = {**os.environ, 'PATH': f'{Path(sys.executable).parent}:{os.environ["PATH"]}'}
    first, *rest = COMMANDS
    r = subprocess.run(shlex.split(first), cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, f'{first}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}'
    assert 'Traceback' not in r.stderr, first
    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()   # a command's --threads must not outlive the test
    try:
        for command in rest:
            argv = shlex.split(command)
            assert argv[0] == 'edgefbg', command
            rc = main(argv[1:])
            out, err = capfd.readouterr()
            assert rc == 0, f'{command}\n{out[-2000:]}\n{err[-2000:]}'
            assert 'Traceback' not in err, command
    finally:
        torch.set_num_threads(threads)
    assert (tmp_path / 'runs' / 'readme' / 'today.onnx').is_file()

