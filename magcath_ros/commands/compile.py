"""``magcath compile``: compile every kernel the nodes use into numba's cache, now.

The kernels of the model, its dynamics and the MR images (numba, ``cache=True``) compile
on their first use after an install or an upgrade (``bench/results/compile_time.md``
says how long): without this step, the first start of a node spends that time before it
subscribes to anything. Run it once
after ``pip install`` or ``colcon build``, as the user the nodes run as:

    magcath compile [--cache-dir DIR]

The cache goes where numba puts it: ``NUMBA_CACHE_DIR`` (or ``--cache-dir``, which sets
it for this run), else ``__pycache__`` beside the sources when that is writable, else
numba's per-user cache directory. For a read-only install (a ROS install under /opt),
compile into a directory the nodes can read and start them with the same
``NUMBA_CACHE_DIR``. Prints how many kernels were compiled or loaded, where the cache is,
and how long it took; exit 0 on success, 1 when a kernel could not be cached.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import time
from pathlib import Path

import numpy as np

from magcath_ros.exit_codes import EXIT_ERROR, EXIT_OK


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``magcath compile``."""
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="numba's cache directory for this run (sets NUMBA_CACHE_DIR)"
    )
    parser.add_argument("--catheter", type=Path, default=None, help="catheter YAML (default: the installed prototype)")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    del ros_args  # compiles, starts no node
    if args.cache_dir is not None:
        args.cache_dir.mkdir(parents=True, exist_ok=True)
        os.environ["NUMBA_CACHE_DIR"] = str(args.cache_dir.resolve())
        if "numba" in sys.modules:  # imported already (in a test): numba reads it at import
            from numba.core import config

            config.reload_config()
    start = time.perf_counter()
    from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
    from magcath_ros.resources import default_catheter_path

    try:
        catheter = load_catheter(args.catheter or default_catheter_path())
    except (OSError, ValueError) as exc:
        print(f"magcath compile: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    # What the nodes load at start-up: the model node's and the simulator's solves, and the
    # inverse node's iteration (tip Jacobian, bounded quadratic step), for both schemes.
    for scheme in ("midpoint", "paper"):
        InverseSolver(DeflectionModel(catheter, segments=7, scheme=scheme))
    _warm_dynamics_and_imaging(DeflectionModel(catheter, segments=7))
    kernels = _kernels()
    compiled = sum(sum(k.stats.cache_misses.values()) for k in kernels)
    loaded = sum(sum(k.stats.cache_hits.values()) for k in kernels)
    where = sorted({k.stats.cache_path for k in kernels if k.stats.cache_path})
    used = [k for k in kernels if k.stats.cache_misses or k.stats.cache_hits]
    # A kernel that another one calls is compiled into its caller: a warm cache loads the callers only.
    print(
        f"magcath compile: {compiled} kernels compiled and {loaded} loaded from the cache in "
        f"{time.perf_counter() - start:.1f} s; cache: {', '.join(where) or 'none'}"
    )
    if compiled and not all(_cached(k) for k in used):
        print(
            "magcath compile: error: some kernels were compiled but could not be cached; "
            "set NUMBA_CACHE_DIR (or --cache-dir) to a writable directory",
            file=sys.stderr,
        )
        return EXIT_ERROR
    return EXIT_OK


def _warm_dynamics_and_imaging(model) -> None:  # type: ignore[no-untyped-def]
    """The simulator's moving catheter (a few steps of the dynamics) and the images: one
    rendered and tracked, as the simulator and the tracker node do at their first frame."""
    from magcath_ros.imaging.render import render, scene_from_solution
    from magcath_ros.imaging.slices import CORONAL
    from magcath_ros.imaging.tracker import Tracker
    from magcath_ros.model.dynamics import CatheterDynamics

    field = (-3.0, 0.0, 0.0)
    currents = np.zeros(len(model.coil_names))
    currents[0] = 0.05
    dynamics = CatheterDynamics(model)
    state = dynamics.rest(np.zeros_like(currents), field)
    dynamics.simulate(state, lambda _t: currents, field, 0.03, 0.01)
    solution = model.solve(currents=currents, field=field)
    image = render(CORONAL, scene=scene_from_solution(model, solution), rng=np.random.default_rng(0))
    Tracker(model, [CORONAL]).track({CORONAL.frame_id: image}, currents, field)


def _kernels() -> list:
    """Every numba kernel defined in ``magcath_ros.model`` and ``magcath_ros.imaging``."""
    from numba.core.registry import CPUDispatcher

    import magcath_ros.imaging as imaging
    import magcath_ros.model as model

    found = []
    for package in (model, imaging):
        for info in pkgutil.iter_modules(package.__path__):
            module = importlib.import_module(f"{package.__name__}.{info.name}")
            found.extend(
                obj
                for obj in vars(module).values()
                if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == module.__name__
            )
    return found


def _cached(kernel) -> bool:  # type: ignore[no-untyped-def]
    """Whether ``kernel``'s cache directory holds its index file (numba writes one per function)."""
    path = kernel.stats.cache_path
    if not path:
        return False
    stem = kernel.py_func.__qualname__
    return any(
        p.name.startswith(f"{Path(kernel.py_func.__code__.co_filename).stem}.{stem}-") and p.suffix == ".nbi"
        for p in Path(path).iterdir()
    )
