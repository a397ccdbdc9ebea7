"""The Hyperband search on Optuna (docs/tuning.md): ``edgefbg tune``.

``run`` the entry point (``run_tune``); ``plan`` a stage's studies and options; ``objective``
one trial (train, export, score); ``space`` the search spaces of the paper's Tables A1–A3;
``sampler`` the sampler and the Hyperband pruner; ``storage`` the study database (SQLite or
PostgreSQL) and its locks; ``recovery`` trials of a dead worker; ``states`` the trial states
the search adds (rejected, diverged); ``report`` the stage's report and best configuration;
``latency`` a trial's ONNX latency. Imports the training side (torch) through
:mod:`edgefbg_ros.learn`; nothing in ``learn`` imports this package.
"""
