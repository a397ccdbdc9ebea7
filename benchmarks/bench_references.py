"""References for the shape estimators (issue 35 items 2 and 3), named as references.

**Benchmark only: reads the twin's truth, forward model and constants** (docs/design.md §5),
through `edgefbg_ros.evaluate.references`, whose docstring defines every row. One table per
shape prior (``shapes.REAL_LIKE``, the twin's default, preset ``paper``; and the smooth
``shapes.SMOOTH``, preset ``smooth``, the default until 2026-12-24), tip median [mm] against
the noise-free markers. Rows: three plane oracles
(the natural spline; prior-aware linear: ridge from the 10 plane curvatures to the field;
prior-aware nonlinear: the best of `references.NONLINEAR_CANDIDATES` on the held-out part of
the training truth), each fed

- the true planes;
- the planes an efficient estimator reads from W = 3 spectra (one sample's), W = 10 and
  W = 30 (a model of the recent past), with the drifts estimated and the setup's constants
  known: the Cramér–Rao covariance, with the shape's motion across the window (shape held,
  or constant velocity) as `references.Fisher.window_estimates` accounts for it;
- W = 30 with the shape standing still: the window's information without its motion, not an
  estimator of a moving shape.

The maps are fitted on training truth only (`references.training_fields`: seed
``TRAIN_SEED``, setups 60-83, of the column's prior), never on a scored recording. Columns, the
set of ``bench_generalize``: never-seen recordings of the known setups 0-23 (seed 7); never-seen
setups 24-35 (seed 4242, 4 x 5 s); a 60-s recording of setup 0 (seed 7); setup 0 driven by
both whole vendored real recordings (``sim/real_shapes``; its maps are the prior's); the
known-setup recordings again at twice the read-out noise (``bench_noise``'s k = 2). Then the
Cramér–Rao s.d. of a between-plane bump (`references.between_plane_bumps`, zero where the
planes are read) beside the prior's spread of the same bump, per gap.

**Between-plane optics** (issue 35 item 3): the same rows and the bump's Cramér–Rao s.d. on
twins whose bend loss and bend birefringence, the only optics that see the curvature between
the planes, are scaled by ``optics.bend_optics_scale`` (docs/physics.md §5): the cited
coefficients (1x) and stronger ones, on the columns ``--bend-columns`` (default the known
setups' ``sessions``), with each prior's maps (fitted on shapes alone, which the optics do not
change). Every scale draws the same noise (common random numbers, seeded by ``--seed``), so
its columns differ by the optics alone; the 1x column is therefore measured again and differs
from the tables above by its draws.

    .venv/bin/python benchmarks/bench_references.py [--quick] [--stride 10] [--seed 0]
        [--bend-optics 1,3] [--bend-columns sessions] [--bend-only]

``--quick`` (development) shrinks every column, the training truth and the model choice.
``--bend-only`` measures and prints the between-plane optics alone.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edgefbg_ros.evaluate import references as ref
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.shapes import markers_from_kappa
from edgefbg_ros.sim.simulate import real_shape_sources
from edgefbg_ros.sim.twin import SessionStream, State, Twin

REPO = Path(__file__).resolve().parents[1]
TRUE = 'true planes'
SETTINGS = (
    # (row, window W, motion order, static)
    ('W = 3 spectra', 3, 0, False),
    ('W = 10, shape held', 10, 0, False),
    ('W = 10, constant velocity', 10, 1, False),
    ('W = 30, shape held', 30, 0, False),
    ('W = 30, constant velocity', 30, 1, False),
    ('W = 30, shape standing still (information only)', 30, 0, True),
)
MAX_WINDOW = max(s[1] for s in SETTINGS)
ORACLES = ('spline plane oracle', 'prior-aware linear', 'prior-aware nonlinear')
PRIORS = {'realistic prior `REAL_LIKE` (`paper`, the default)': 'paper',
          'smooth prior `SMOOTH` (`smooth`)': 'smooth'}
REAL = ('1606_3min_first', '1606_3min_second')
BEND_SCALES = (1.0, 3.0)
"""``optics.bend_optics_scale`` of the between-plane optics section, by default."""
BEND_STREAM = 35
"""The between-plane optics draw their noise from ``[--seed, BEND_STREAM]``, a stream of their
own, restarted at every scale."""


def stamp() -> str:
    """Date, commit (with a note when the tree differs from it), machine and load."""
    def git(*a):
        return subprocess.run(['git', *a], cwd=REPO, capture_output=True,
                              text=True).stdout.strip()
    commit = git('rev-parse', '--short', 'HEAD')
    dirty = ' + uncommitted changes' if git('status', '--porcelain', '--untracked-files=no') \
        else ''
    cpu = platform.processor() or platform.machine()
    try:
        info = Path('/proc/cpuinfo').read_text()
        cpu = next(line.split(':', 1)[1].strip() for line in info.splitlines()
                   if line.startswith('model name'))
        flags = next(line for line in info.splitlines() if line.startswith('flags')).split()
        cpu += ' (' + ', '.join(f for f in ('avx512_bf16', 'avx512f', 'avx2') if f in flags)[:40]\
            + ')'
    except (OSError, StopIteration):
        pass
    return (f'{datetime.date.today().isoformat()}, `{commit}`{dirty}, {cpu}, '
            f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}')


@dataclass
class Run:
    """One recording of a column: setup index, seed, recording number, seconds (None: the
    whole real recording), real recording name, every ``stride``-th frame scored."""

    setup: int
    seed: int
    index: int
    seconds: float | None
    real: str | None
    stride: int


def columns(quick: bool, stride: int) -> dict[str, list[Run]]:
    """The columns' recordings (`bench_generalize`'s seeds and setups; smaller with quick)."""
    short = max(1, stride // 5)
    if quick:
        return {
            'sessions': [Run(s, 7, 0, 0.55, None, short) for s in range(0, 24, 6)],
            'new setups': [Run(s, 4242, 0, 2.0, None, stride) for s in (24, 30)],
            '60 s': [Run(0, 7, 0, 10.0, None, stride)],
            'real shapes': [Run(0, 7, 0, 20.0, REAL[0], stride)],
        }
    return {
        'sessions': [Run(s, 7, k, 0.55, None, short) for s in range(24) for k in range(2)],
        'new setups': [Run(s, 4242, k, 5.0, None, stride) for s in range(24, 36)
                       for k in range(4)],
        '60 s': [Run(0, 7, 0, 60.0, None, stride)],
        'real shapes': [Run(0, 7, k, None, name, stride) for k, name in enumerate(REAL)],
    }


NOISY = 'sessions, 2x read-out noise'
"""The ``sessions`` recordings at ``bench_noise``'s k = 2."""


@dataclass
class Column:
    """Per scored sample: the true field's noise-free markers, the true planes, the planes
    each setting reads; for each setting the median plane s.d. (1/m)."""

    truth: list = field(default_factory=list)
    planes: dict = field(default_factory=dict)
    sd: dict = field(default_factory=dict)

    def add(self, key, planes, sd=None):
        self.planes.setdefault(key, []).append(planes)
        if sd is not None:
            self.sd.setdefault(key, []).append(sd)

    def done(self):
        self.truth = np.concatenate(self.truth)
        self.planes = {k: np.concatenate(v) for k, v in self.planes.items()}
        self.sd = {k: float(np.median(np.concatenate(v))) for k, v in self.sd.items()}
        return self


def recording(twin: Twin, run: Run, grid: int):
    """(session, state, scored frames) of one run; the first scored frame has a full window."""
    src, n = None, None
    if run.real is not None:
        src = real_shape_sources(run.real, twin.cfg, 10 ** 7, ref.RATE_HZ)[0]
        n = len(src) if run.seconds is None else min(len(src), int(run.seconds * ref.RATE_HZ))
        src = src[:n]
    else:
        n = int(round(run.seconds * ref.RATE_HZ)) + MAX_WINDOW - 1
    stream = SessionStream(twin, twin.setup_id(run.setup), run.seed, run.index, ref.RATE_HZ,
                           kappa_source=src)
    state = stream.advance(n)
    ends = np.arange(MAX_WINDOW - 1, n, run.stride)
    return stream.session, state, ref.WindowPlan.make(n, ends, MAX_WINDOW, grid)


def measure(twin: Twin, runs: list[Run], rng, grid: int, noisy: bool,
            bump_frames: int, bumps) -> tuple[dict[str, Column], list]:
    """The column (and with ``noisy`` its 2x-noise twin) of ``runs``, and the bump CRB s.d.
    ``[n, B]`` of up to ``bump_frames`` scored frames per recording."""
    basis = ref.plane_basis(twin)
    cols = {'': Column()} | ({NOISY: Column()} if noisy else {})
    crb = []
    for run in runs:
        session, state, plan = recording(twin, run, grid)
        info = ref.Fisher(twin, session, state, basis, plan)
        ends = plan.ends
        truth = markers_from_kappa(state.kappa[ends], twin.cfg.fiber, twin.cfg.mocap)[0]
        for name, col in cols.items():
            col.truth.append(truth)
            col.add(TRUE, twin.planes_of(state.kappa[ends]))
            for row, window, order, static in SETTINGS:
                col.add(row, *info.window_estimates(window, order, rng, 2.0 if name else 1.0,
                                                    static))
        pick = ends[np.linspace(0, len(ends) - 1, min(bump_frames, len(ends))).astype(int)]
        sub = State(state.kappa[pick], state.drift[pick], state.wl_jitter[pick])
        crb.append(ref.bump_crb(twin, session, sub, basis, bumps))
    return {k: c.done() for k, c in cols.items()}, crb


def table(maps: dict, twin: Twin, cols: dict[str, Column]) -> list[str]:
    """Markdown rows: each oracle fed each setting; the planes' s.d. beside the spline's."""
    names = list(cols)
    n = {c: len(cols[c].truth) for c in names}
    lines = ['| plane oracle | planes | ' + ' | '.join(f'{c} (n={n[c]})' for c in names) + ' |',
             '|---|---|' + '---:|' * len(names)]
    first = maps[names[0]]
    for oracle in ORACLES:
        if oracle == ORACLES[2] and first[ORACLES[2]] is first[ORACLES[1]]:
            lines.append(f'| {oracle} | all | = {ORACLES[1]} (no candidate beat it on the '
                         'held-out training truth) |' + ' |' * (len(names) - 1))
            continue
        for key in (TRUE,) + tuple(s[0] for s in SETTINGS):
            cells = []
            for c in names:
                col = cols[c]
                err = ref.tip_errors(twin, maps[c][oracle](col.planes[key]), col.truth)
                sd = f' ({col.sd[key]:.2f})' if key in col.sd and oracle == ORACLES[0] else ''
                cells.append(f'{np.median(err):.1f}{sd}')
            lines.append(f'| {oracle} | {key} | ' + ' | '.join(cells) + ' |')
    return lines


def gap_sd(crb: np.ndarray, g: int) -> str:
    """Median CRB s.d. over frames and both components of the gap whose first bump is g."""
    return f'{np.median(crb[:, g:g + 2]):.3g}'


def gap_rms(rms: np.ndarray, g: int) -> str:
    """RMS over both components of the gap whose first bump is g."""
    return f'{np.sqrt(np.mean(rms[g:g + 2] ** 2)):.2f}'


def bend_optics(preset: str, maps: dict, prior_rms: np.ndarray, plan: dict[str, list[Run]],
                names: list[str], scales: list[float], seed: int, grid: int,
                bump_frames: int) -> list[str]:
    """Markdown lines of one prior's between-plane optics: the references table of columns
    ``names`` at each of ``scales`` (`optics.bend_optics_scale`), every scale with the noise
    draws of ``seed``, then the bump CRB s.d. of each beside the prior rms."""
    cols, crbs = {}, {}
    for scale in scales:
        twin = Twin(get_preset(preset, optics__bend_optics_scale=scale))
        bumps, labels = ref.between_plane_bumps(twin)
        rng = np.random.default_rng([seed, BEND_STREAM])
        for name in names:
            key = f'{name}, {scale:g}x bend optics'
            got, crb = measure(twin, plan[name], rng, grid, False, bump_frames, bumps)
            cols[key], crbs[key] = got[''], np.concatenate(crb)
    all_maps = {c: {ORACLES[0]: ref.spline_map(twin), **maps} for c in cols}
    lines = table(all_maps, twin, cols) + ['']
    lines.append('| gap | ' + ' | '.join(f'CRB s.d., {c}' for c in crbs) + ' | prior rms |')
    lines.append('|---|' + '---:|' * (len(crbs) + 1))
    for g in range(0, len(labels), 2):
        lines.append(f'| {labels[g].split(",")[0]} | '
                     + ' | '.join(gap_sd(crb, g) for crb in crbs.values())
                     + f' | {gap_rms(prior_rms, g)} |')
    return lines


def scale_list(text: str) -> list[float]:
    """``--bend-optics``: comma-separated non-negative scales."""
    try:
        scales = [float(v) for v in text.split(',') if v.strip()]
    except ValueError:
        scales = []
    if not scales or min(scales) < 0:
        raise argparse.ArgumentTypeError(f'expected non-negative scales like 1,3, got {text!r}')
    return scales


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='small columns (development)')
    ap.add_argument('--stride', type=int, default=10, help='every n-th frame (default 10)')
    ap.add_argument('--grid', type=int, default=5,
                    help='the Jacobian every n-th frame of a window (default 5)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the noise draws')
    ap.add_argument('--bend-optics', type=scale_list, default=list(BEND_SCALES),
                    help='optics.bend_optics_scale values of the between-plane optics '
                         'section (default 1,3)')
    ap.add_argument('--bend-columns', default='sessions',
                    help='columns measured at each scale, comma-separated (default sessions)')
    ap.add_argument('--bend-only', action='store_true',
                    help='the between-plane optics section alone')
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f'*{stamp()}*')
    rng = np.random.default_rng(args.seed)
    grid = args.grid * (2 if args.quick else 1)
    plan = columns(args.quick, max(1, args.stride))
    bend_names = [c.strip() for c in args.bend_columns.split(',') if c.strip()]
    unknown = sorted(set(bend_names) - set(plan))
    if unknown or not bend_names:
        ap.error(f'--bend-columns: {unknown or "none"} given; the columns are '
                 f'{", ".join(plan)}')
    train = dict(recordings=3, seconds=4.0, setups=range(60, 72)) if args.quick else {}
    fit = dict(candidates=ref.NONLINEAR_CANDIDATES[:1]) if args.quick else {}
    bump_frames = 5 if args.quick else 20
    real_cols = None
    bump_rows = {}
    tables, kept = [], {}
    for title, preset in PRIORS.items():
        twin = Twin(get_preset(preset))
        bumps, labels = ref.between_plane_bumps(twin)
        fields, rec = ref.training_fields(twin, **train)
        maps, choices = ref.fit_plane_maps(twin, fields, rec, **fit)
        prior_rms = ref.bump_prior_rms(twin, fields, bumps)
        kept[title] = (preset, maps, prior_rms)
        if args.bend_only:
            continue
        cols, crbs = {}, {}
        for name, runs in plan.items():
            if name == 'real shapes' and real_cols is not None:
                cols[name] = real_cols
                continue
            got, crbs[name] = measure(twin, runs, rng, grid, name == 'sessions', bump_frames,
                                      bumps)
            cols[name] = got['']
            if NOISY in got:
                cols[NOISY] = got[NOISY]
            if name == 'real shapes':
                real_cols = cols[name]
                real_crb = crbs[name]
        order = [c for c in list(plan) + [NOISY] if c in cols]
        cols = {c: cols[c] for c in order}
        all_maps = {c: {ORACLES[0]: ref.spline_map(twin), **maps} for c in cols}
        tables.append((title, len(fields), choices, table(all_maps, twin, cols)))
        bump_rows[title] = (labels, np.concatenate(crbs['sessions']), prior_rms)
        print(f'{title}: done, {time.perf_counter() - t0:.0f} s', flush=True)
    bend = {title: bend_optics(preset, maps, rms, plan, bend_names, args.bend_optics,
                               args.seed, grid, bump_frames)
            for title, (preset, maps, rms) in kept.items()}
    print(f'between-plane optics: done, {time.perf_counter() - t0:.0f} s', flush=True)
    if not args.bend_only:
        print_references(tables, bump_rows, twin, real_crb, bumps)
    print_bend_optics(bend)
    print(f'\n*wall {time.perf_counter() - t0:.0f} s; load average at the end '
          f'{os.getloadavg()[0]:.1f}*')
    return 0


def print_references(tables: list, bump_rows: dict, twin: Twin, real_crb: list,
                     bumps: np.ndarray) -> None:
    """The references tables of every prior and the between-plane bump table."""
    real_fields = np.concatenate([real_shape_sources(name, twin.cfg, 10 ** 7, ref.RATE_HZ)[0]
                                  for name in REAL])
    print('\nTip median [mm] against the noise-free markers; in brackets the planes\' '
          'Cramér–Rao s.d. [1/m] (drifts estimated, the setup\'s constants known). '
          'References, not bounds: each row is one estimator given information no real '
          'estimator has.')
    for title, n_train, choices, lines in tables:
        print(f'\n**{title}**; maps fitted on {n_train} training fields: '
              + '; '.join(f'{k}: {v}' for k, v in choices.items()) + '\n')
        print('\n'.join(lines))
    print('\nBetween-plane bump (`references.between_plane_bumps`, peak 1/m): its Cramér–Rao '
          's.d. from 3 spectra with the planes and drifts estimated (median over the '
          '`sessions` frames; real shapes: over the real-shape column\'s), and the rms of the '
          'same bump in the shape the planes do not explain (prior rms) [1/m]:\n')
    titles = list(bump_rows)
    print('| gap | ' + ' | '.join(f'CRB s.d., {t}' for t in titles) + ' | CRB s.d., real shapes | '
          + ' | '.join(f'prior rms, {t}' for t in titles) + ' | rms, real shapes |')
    print('|---|' + '---:|' * (2 * len(titles) + 2))
    labels = bump_rows[titles[0]][0]
    real_rms = ref.bump_prior_rms(twin, real_fields, bumps)
    real_sd = np.median(np.concatenate(real_crb), axis=0)
    for g in range(0, len(labels), 2):
        gap = labels[g].split(',')[0]
        cells = [gap_sd(bump_rows[t][1], g) for t in titles]
        cells.append(f'{np.median(real_sd[g:g + 2]):.3g}')
        cells += [gap_rms(bump_rows[t][2], g) for t in titles]
        cells.append(gap_rms(real_rms, g))
        print(f'| {gap} | ' + ' | '.join(cells) + ' |')


def print_bend_optics(bend: dict[str, list[str]]) -> None:
    """The between-plane optics section: each prior's references and bump table."""
    print('\nBetween-plane optics: the bend loss and bend birefringence scaled by '
          '`optics.bend_optics_scale` (1x: the cited coefficients, docs/physics.md §5). The '
          'references\' rows on each scale\'s twin (the same maps, the same noise draws at '
          'every scale), then the bump\'s Cramér–Rao s.d. from 3 spectra (median over the '
          'column\'s frames) beside the prior rms [1/m].')
    for title, lines in bend.items():
        print(f'\n**{title}**\n')
        print('\n'.join(lines))


if __name__ == '__main__':
    raise SystemExit(main())
