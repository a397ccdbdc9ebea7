"""The one-command recipes of the shipped files (models/recipes/*.sh) still parse.

A recipe runs for hours, so CI does not run one; it dry-runs each in ``sh`` with ``edgefbg``
stubbed (:data:`STUBS`), so that the shell's own loops and expansions give the command lines,
and checks that every ``edgefbg`` command parses with today's command line (an option renamed
or removed fails here), and that the repository files it names exist (docs/design.md §8).
"""

import os
import subprocess
from pathlib import Path

import pytest

from edgefbg_ros.cli import VERBS, _build_parser

REPO = Path(__file__).resolve().parents[2]
RECIPES = sorted((REPO / 'models' / 'recipes').glob('*.sh'))


STUBS = r"""
edgefbg() { for a in "$@"; do printf '%s\037' "$a"; done; printf '\036'; }
mkdir() { :; }
cp() { :; }
"""
"""What a dry run of a recipe replaces: every ``edgefbg`` command prints its argv (unit
separator between arguments, record separator after each command); the file commands do
nothing. ``PATH`` is empty, so any other external command fails the run by name."""


def commands(path: Path, env: dict[str, str]) -> list[list[str]]:
    """The ``edgefbg`` command lines of a shell recipe as ``sh`` runs it (a dry run: loops,
    ``$VAR`` and ``${VAR:-default}`` are the shell's own), ``env['1']`` its first argument and
    the other keys its environment."""
    env = dict(env)
    args = [env.pop('1')] if '1' in env else []
    run = subprocess.run(['/bin/sh', '-c', STUBS + '. "$RECIPE"\n', 'sh', *args],
                         env={'PATH': '', 'RECIPE': str(path), **env}, cwd=REPO,
                         capture_output=True, text=True)
    assert run.returncode == 0, f'{path.name} (dry run): {run.stderr}'
    return [record.split('\037')[:-1] for record in run.stdout.split('\036')[:-1]]


def test_every_shipped_model_file_has_its_recipe():
    """One command per shipped file (issue 36 item 5): models/X.onnx comes from
    models/recipes/X.sh, which writes a file of that name."""
    shipped = sorted((REPO / 'models').glob('*.onnx'))
    assert shipped
    for model in shipped:
        recipe = REPO / 'models' / 'recipes' / f'{model.stem}.sh'
        assert recipe.is_file(), f'{model.name} has no recipe {recipe.relative_to(REPO)}'
        written = [argv[argv.index('-o') + 1] for argv in commands(recipe, {'1': 'OUT'})
                   if '-o' in argv]
        assert any(Path(w).name == model.name for w in written), \
            f'{recipe.name} writes no {model.name}'


TEMPORAL = REPO / 'models' / 'recipes' / 'edgefbg_temporal.sh'
VARIANTS = [(p, {}) for p in RECIPES] + [
    (TEMPORAL, {'MIX': 'smooth', 'TWIN': 'optics.bend_optics_scale=3 spectrometer.read_noise_e=15',
                'CONFIG': 'models/configs/frames1_paper.yaml'})]


@pytest.mark.parametrize('path, env', VARIANTS,
                         ids=[p.name + (' ' + ' '.join(e) if e else '') for p, e in VARIANTS])
def test_every_command_of_a_recipe_parses(path, env, tmp_path):
    lines = commands(path, {'1': str(tmp_path), **env})
    assert lines, f'{path.name} runs no edgefbg command'
    assert os.access(path, os.R_OK)
    syntax = subprocess.run(['sh', '-n', str(path)], capture_output=True, text=True)
    assert syntax.returncode == 0, f'{path.name}: {syntax.stderr}'
    for argv in lines:
        assert argv[0] in VERBS, f'{path.name}: unknown verb in {argv}'
        _build_parser(argv[0]).parse_args(argv)          # SystemExit(2) on a bad option
        for arg in argv:
            if arg.startswith('models/'):
                assert (REPO / arg).exists(), f'{path.name} names {arg}, which is not there'


def test_a_recipe_with_an_unknown_option_fails(tmp_path):
    bad = tmp_path / 'bad.sh'
    bad.write_text('OUT=${1:-runs/x}\nedgefbg train --data sim:paper \\\n    --no-such-option '
                   '-o "$OUT/run"\n')
    (argv,) = commands(bad, {})
    assert argv == ['train', '--data', 'sim:paper', '--no-such-option', '-o', 'runs/x/run']
    with pytest.raises(SystemExit):
        _build_parser(argv[0]).parse_args(argv)


def test_the_temporal_recipes_twin_settings_reach_every_recording_it_simulates(tmp_path):
    """``TWIN`` (a list of twin settings) goes to every ``simulate`` as ``--set`` and to the
    training stream as ``--sim-set``; without it no recording carries one (the 3x-optics arm,
    benchmarks/README.md "A model trained on the 3x twin")."""
    twin = ['optics.bend_optics_scale=3', 'spectrometer.read_noise_e=15']

    def settings(argv, flag):
        return [argv[i + 1] for i, a in enumerate(argv) if a == flag]

    lines = commands(TEMPORAL, {'1': str(tmp_path), 'TWIN': ' '.join(twin)})
    simulated = [argv for argv in lines if argv[0] == 'simulate']
    (train,) = [argv for argv in lines if argv[0] == 'train']
    assert len(simulated) == 6
    for argv in simulated:
        assert set(twin) <= set(settings(argv, '--set')), argv
    assert set(twin) <= set(settings(train, '--sim-set'))
    plain = commands(TEMPORAL, {'1': str(tmp_path)})
    assert not any(set(twin) & set(settings(argv, '--set') + settings(argv, '--sim-set'))
                   for argv in plain)
