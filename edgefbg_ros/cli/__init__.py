"""The offline command line ``edgefbg`` (docs/design.md §8).

Each verb lives in its own module ``edgefbg_ros.cli.<module>`` exposing
``add_parser(subparsers)``, which registers the verb's sub-parser and sets ``func`` to a
callable ``func(args) -> int``. Only the verb that runs is imported (through ``importlib``, the
one deliberate deferred import of the package): ``edgefbg evaluate`` does not pay for torch,
``edgefbg --help`` imports no verb at all, and a verb whose optional dependencies are missing
fails with a clear message instead of breaking the whole CLI.

Exit codes: 0 success; 2 bad input, one line naming it (a bad command line, a missing file,
any :class:`~edgefbg_ros.errors.EdgefbgError`: a malformed file, a value out of range); 1 a
failure at run time (an ``OSError`` such as a full disk, one line; or a verb's own 1); 1 and an
"internal error — please report" line with the traceback for anything else, which is a bug,
not bad input (docs/design.md §8).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback

from edgefbg_ros.errors import EdgefbgError

VERBS: dict[str, tuple[str, str]] = {
    'simulate': ('simulate', 'simulate sessions of the digital twin to a data set or bag'),
    'figures': ('figures', 'render figures of the twin: spectra and shapes'),
    'dataset': ('dataset', 'data set tools: build a data set from bags'),
    'check': ('check', 'check a data set, model or bag against its contract'),
    'bag': ('bag', 'bag tools: info, repair'),
    'baseline': ('baseline', 'fit a classical or ridge baseline'),
    'evaluate': ('evaluate', 'evaluate a model or baseline on a data set or bags'),
    'twin': ('twin', 'the twin of your fiber: fit its constants to recordings'),
    'train': ('train', 'train a CNN / Siamese model'),
    'export': ('export', 'export a trained run to ONNX'),
    'calibrate': ('calibrate', 'adapt a model to a new setup from a short recording'),
    'uncertainty': ('uncertainty', 'fit a model\'s sigma per shape on recordings it never saw'),
    'tune': ('tune', 'Hyperband search on Optuna'),
    'compare': ('compare', "reproduce the paper's study on a data set"),
    'demo': ('demo', 'live demo: sim driver -> inference node'),
}


def add_model_io(p: argparse.ArgumentParser, data_help: str) -> None:
    """``--model MODEL_ONNX --data PATH... -o OUT_ONNX``: the verbs that rewrite a model file."""
    p.add_argument('--model', required=True, metavar='MODEL_ONNX')
    p.add_argument('--data', nargs='+', required=True, metavar='PATH', help=data_help)
    p.add_argument('-o', '--output', required=True, metavar='OUT_ONNX')


def _build_parser(verb: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='edgefbg', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='verb', metavar='VERB')
    for name, (module, help_text) in VERBS.items():
        if name != verb:
            sub.add_parser(name, help=help_text)
            continue
        try:
            mod = importlib.import_module(f'{__name__}.{module}')
        except ModuleNotFoundError as exc:
            missing = sub.add_parser(name, help=help_text, add_help=False)
            missing.add_argument('rest', nargs=argparse.REMAINDER)
            missing.set_defaults(func=lambda _args, v=name, e=exc: _missing_dependency(v, e))
            continue
        mod.add_parser(sub)
    return parser


def _missing_dependency(verb: str, exc: ModuleNotFoundError) -> int:
    print(f"edgefbg {verb}: needs the Python package '{exc.name}', not installed here "
          "(the training verbs need the 'train' extra: pip install -c constraints.txt "
          "'.[train]')", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``edgefbg`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    verb = argv[0] if argv and argv[0] in VERBS else None
    parser = _build_parser(verb)
    args = parser.parse_args(argv)
    if not getattr(args, 'func', None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (FileNotFoundError, EdgefbgError) as exc:
        print(f'edgefbg {args.verb}: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'edgefbg {args.verb}: error: {exc}', file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - a bug: say so, with what is needed to fix it
        traceback.print_exc()
        print(f'edgefbg {args.verb}: internal error — please report it with the traceback '
              f'above: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
