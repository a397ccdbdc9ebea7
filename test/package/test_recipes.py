"""The one-command recipes of the shipped files (models/recipes/*.sh) still parse.

A recipe runs for hours, so CI does not run one; it checks that every ``edgefbg`` command in
each recipe parses with today's command line (an option renamed or removed fails here), and
that the repository files it names exist (docs/design.md §8).
"""

import os
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from edgefbg_ros.cli import VERBS, _build_parser

REPO = Path(__file__).resolve().parents[2]
RECIPES = sorted((REPO / 'models' / 'recipes').glob('*.sh'))


def commands(path: Path, env: dict[str, str]) -> list[list[str]]:
    """The ``edgefbg`` command lines of a shell recipe, continuations joined, ``$VAR`` and
    ``${VAR:-default}`` expanded from the recipe's own assignments and ``env``."""
    text = re.sub(r'\\\n\s*', ' ', path.read_text())
    values = dict(env)

    def expand(s: str) -> str:
        s = re.sub(r'\$\{(\w+):-([^}]*)\}', lambda m: values.get(m[1], m[2]), s)
        return re.sub(r'\$\{?(\w+)\}?', lambda m: values.get(m[1], ''), s)

    out = []
    for line in text.splitlines():
        line = line.split(' #', 1)[0].strip()
        if not line or line.startswith('#'):
            continue
        assignment = re.fullmatch(r'(\w+)=(.*)', line)
        if assignment:
            values[assignment[1]] = shlex.split(expand(assignment[2]) or "''")[0]
        elif line.startswith('edgefbg '):
            out.append(shlex.split(expand(line))[1:])
    return out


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


@pytest.mark.parametrize('path', RECIPES, ids=lambda p: p.name)
def test_every_command_of_a_recipe_parses(path, tmp_path):
    lines = commands(path, {'1': str(tmp_path)})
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
