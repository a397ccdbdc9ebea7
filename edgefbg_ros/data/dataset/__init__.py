"""Data sets, ROS-free (docs/design.md §5): arrays, files, sources, splits.

``arrays`` the data-set arrays and their ``.npz`` files; ``session_bags`` recordings ↔
calibration bags and their ids; ``pairing`` bags → data sets (spectra paired with mocap);
``load`` the loader of any source (``.npz``, bags, a folder of bags); ``splits``
train/val/test splits (random, held-out recordings, setups, sensors). Built on
:mod:`edgefbg_ros.data.bag`. The package itself imports nothing.
"""
