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

With more than one core, the moving catheter's kernels compile in a second process while
this one compiles the static model's; this one then loads them as a node would, and
compiles itself whatever that process did not leave in the cache.
"""

from __future__ import annotations

import argparse
import importlib
import multiprocessing
import os
import pkgutil
import sys
import time
from concurrent.futures import Future, ProcessPoolExecutor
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
    from magcath_ros.model import load_catheter
    from magcath_ros.resources import default_catheter_path

    catheter_path = args.catheter or default_catheter_path()
    try:
        catheter = load_catheter(catheter_path)
    except (OSError, ValueError) as exc:
        print(f"magcath compile: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    # The moving catheter's kernels compile in a second process on another core while this
    # one compiles the static model's; then this one loads them (or compiles what that
    # process could not). One process where there is one core.
    helper = _start_dynamics_process(catheter_path) if (os.cpu_count() or 1) > 1 else None
    _warm_statics(catheter)
    compiled_elsewhere = _finish(helper)
    _warm_dynamics(catheter)
    kernels = _kernels()
    compiled_here = {_name(k) for k in kernels if k.stats.cache_misses}
    compiled = len(compiled_here | compiled_elsewhere)
    loaded = len({_name(k) for k in kernels if k.stats.cache_hits} - compiled_elsewhere)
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


def _warm_statics(catheter) -> None:  # type: ignore[no-untyped-def]
    """What the nodes load at start-up for the static model: the model node's and the
    simulator's solves and the inverse node's iteration (tip Jacobian, bounded quadratic
    step), for both schemes; and an image rendered from a solve and tracked, as the
    simulator and the tracker node do at their first frame."""
    from magcath_ros.imaging.render import render, scene_from_solution
    from magcath_ros.imaging.slices import CORONAL
    from magcath_ros.imaging.tracker import Tracker
    from magcath_ros.model import DeflectionModel, InverseSolver

    for scheme in ("midpoint", "paper"):
        InverseSolver(DeflectionModel(catheter, segments=7, scheme=scheme))
    model = DeflectionModel(catheter, segments=7)
    currents = _some_currents(model)
    solution = model.solve(currents=currents, field=_FIELD)
    image = render(CORONAL, scene=scene_from_solution(model, solution), rng=np.random.default_rng(0))
    Tracker(model, [CORONAL]).track({CORONAL.frame_id: image}, currents, _FIELD)


def _warm_dynamics(catheter) -> None:  # type: ignore[no-untyped-def]
    """The simulator's moving catheter: a few steps of the dynamics from the straight
    catheter (no static solve, so that this compiles beside :func:`_warm_statics`), and
    an image of the moving catheter rendered."""
    from magcath_ros.imaging.render import render, scene_from_pose
    from magcath_ros.imaging.slices import CORONAL
    from magcath_ros.model import DeflectionModel
    from magcath_ros.model.dynamics import CatheterDynamics

    model = DeflectionModel(catheter, segments=7)
    currents = _some_currents(model)
    dynamics = CatheterDynamics(model)
    state = dynamics.simulate(dynamics.at_rest(model.rod.rest_angles), currents, _FIELD, 0.03, 0.01).states[-1]
    scene = scene_from_pose(model, state.positions, state.rotations, currents, _FIELD)
    render(CORONAL, scene=scene, rng=np.random.default_rng(0))


_FIELD = (-3.0, 0.0, 0.0)


def _some_currents(model) -> np.ndarray:  # type: ignore[no-untyped-def]
    currents = np.zeros(len(model.coil_names))
    currents[0] = 0.05
    return currents


def _start_dynamics_process(catheter_path: Path) -> tuple[ProcessPoolExecutor, Future] | None:
    """:func:`_dynamics_in_a_process` started in a fresh process (None if it cannot start)."""
    try:
        pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        return pool, pool.submit(_dynamics_in_a_process, str(catheter_path))
    except OSError:
        return None


def _dynamics_in_a_process(catheter_path: str) -> set[str]:
    """In the second process: :func:`_warm_dynamics`; the names of the kernels it compiled."""
    from magcath_ros.model import load_catheter
    from magcath_ros.model.compile_notice import NOTICE

    NOTICE.told = True  # the first process has said it compiles
    _warm_dynamics(load_catheter(Path(catheter_path)))
    return {_name(k) for k in _kernels() if k.stats.cache_misses}


def _finish(helper: tuple[ProcessPoolExecutor, Future] | None) -> set[str]:
    """Wait for the second process: the kernels it compiled (none if it failed: this
    process then compiles them itself)."""
    if helper is None:
        return set()
    pool, future = helper
    try:
        return future.result()
    except Exception as exc:  # whatever failed there, this process compiles it
        print(f"magcath compile: the second process failed ({exc!r}); compiling its kernels here", file=sys.stderr)
        return set()
    finally:
        pool.shutdown()


def _name(kernel) -> str:  # type: ignore[no-untyped-def]
    return f"{kernel.py_func.__module__}.{kernel.py_func.__qualname__}"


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
