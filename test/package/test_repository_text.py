"""The repository speaks of the product, and its docstrings hold no measured figure.

Two rules over the tracked files (``git ls-files``), so they hold on every clone:

- **No numbered work rounds.** A reader of a clone cannot resolve a development round cited
  by its number (the word "session" and a number, or a range of them); a date, a commit hash
  or a model id can be. The word *session* stays the product's word for a recording
  (``setup0_session703``, ``--sessions 30``), and the code may print a recording's number:
  the rule reads prose only (text files, and the docstrings and comments of Python files).
- **No measured figure in a docstring, comment or parameter description of the package.** A
  figure written there goes stale the day the model or the machine changes, and nothing
  re-measures it; tables come from ``benchmarks/`` (stamped with date, commit and machine) and
  the docstring cites the benchmark. A measured figure is recognised by its shape:
  millimetres of a tip, RMSE or median error, millimetres that something gave or reached, or
  a rate in samples per second. Constants of the fiber and the twin and defaults (``15 mm
  apart``, ``302.5 mm polyline``, ``30 ms``) pass.
"""

import ast
import functools
import io
import re
import subprocess
import tokenize
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BINARY = {'.onnx', '.png', '.mcap', '.npz', '.gz', '.zst', '.db', '.pt', '.jpg'}

WORK_ROUND = re.compile(
    r'\b[Ss]ession \d+'
    r'|\b[Ss]essions \d+\s*(?:–|-|and|to|,|/)\s*\d+')
MEASURED = re.compile(
    r'\d\s?mm\b[^.;\n]{0,12}?\b(?:tip|RMSE|median|error|uncalibrated|calibrated|validation)\b'
    r'|\b(?:gave|gives|reached|reaches|scored|scores|measured)\b[^;\n]{0,20}?\d\s?mm\b'
    r'|\d+(?:\.\d+)?\s?samples/s')


def tracked_text_files() -> list[Path]:
    out = subprocess.run(['git', 'ls-files', '-z'], cwd=REPO, capture_output=True,
                         check=True).stdout.decode().split('\0')
    paths = [REPO / name for name in out if name]
    return [p for p in paths if p.is_file() and p.suffix not in BINARY]


@functools.cache
def prose_of_module(path: Path) -> list[tuple[int, str]]:
    """(line, text) of a module's docstrings, string statements, comments and field docs."""
    src = path.read_text('utf8')
    texts = []
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) \
                and isinstance(node.value.value, str):
            texts.append((node.lineno, node.value.value))
        if isinstance(node, ast.Call):
            name = getattr(node.func, 'id', getattr(node.func, 'attr', ''))
            if name in ('doc', '_doc', 'param_doc'):
                texts += [(a.lineno, a.value) for a in node.args
                          if isinstance(a, ast.Constant) and isinstance(a.value, str)]
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            texts.append((tok.start[0], tok.string))
    return texts


def test_the_rules_see_what_they_refuse():
    cited = ' '.join(('session', '18', 'file'))     # built from parts: this file cites none
    assert WORK_ROUND.search(cited) and WORK_ROUND.search(' '.join(('sessions', '11–13')))
    assert not WORK_ROUND.search('setup0_session703 and --sessions 30')
    assert MEASURED.search('gave 18.5 mm on') and MEASURED.search('128 mm tip median')
    assert MEASURED.search('~45 samples/s')
    assert MEASURED.search('35.0 mm uncalibrated') and MEASURED.search('reached 26.9 mm')
    assert not MEASURED.search('21 markers, 15 mm apart; smoothing_ms 30 ms')
    assert not MEASURED.search('real polyline 302.5 mm; mocap noise 0.1–0.3 mm')
    assert len(tracked_text_files()) > 100


def test_no_numbered_work_rounds_in_the_repository():
    hits = []
    for path in tracked_text_files():
        try:
            text = path.read_text('utf8')
        except UnicodeDecodeError:
            continue
        prose = (prose_of_module(path) if path.suffix == '.py' else
                 list(enumerate(text.splitlines(), 1)))
        for n, chunk in prose:
            for m in WORK_ROUND.finditer(chunk):
                context = chunk[max(0, m.start() - 40):m.end() + 40].replace('\n', ' ')
                hits.append(f'{path.relative_to(REPO)}:{n}: ...{context}...')
    assert not hits, f'{len(hits)} lines cite a work round:\n' + '\n'.join(hits[:60])


def test_no_measured_figure_in_the_package_docstrings():
    hits = []
    for path in sorted((REPO / 'edgefbg_ros').rglob('*.py')):
        for line, text in prose_of_module(path):
            for m in MEASURED.finditer(text):
                context = text[max(0, m.start() - 40):m.end() + 20].replace('\n', ' ')
                hits.append(f'{path.relative_to(REPO)}:{line}: ...{context}...')
    assert not hits, f'{len(hits)} measured figures in docstrings:\n' + '\n'.join(hits[:80])
