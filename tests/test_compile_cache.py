"""Compiling the kernels: one line says so, the cache serves later processes, and a
read-only install (a ROS install under /opt) caches in the user's cache directory (issue 9).

Each check runs a fresh Python process that compiles one small kernel, so that it
costs seconds, not the whole model's compilation (minutes: bench/results/compile_time.md).
"""

from __future__ import annotations

import os
import shlex
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Compiles (or loads) one kernel of the model package and prints where numba caches it.
PROGRAM = """
import numpy as np
from magcath_ros.model import linalg3
out = np.empty(3)
linalg3.cross(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), out)
assert out.tolist() == [0.0, 0.0, 1.0]
print(linalg3.__file__)
print(linalg3.cross._cache._cache_path)
"""


def run(program: Path, package_root: Path, env: dict[str, str], read_only: Path | None = None) -> list[str]:
    """(stdout lines, notice lines) of the program in a fresh process; with ``read_only``,
    that directory is read-only for it (a read-only bind mount when running as root,
    whom file modes do not stop)."""
    clean = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    command = [sys.executable, str(program)]
    if read_only is not None and os.geteuid() == 0:
        d = shlex.quote(str(read_only))
        mount = f"mount --bind {d} {d} && mount -o remount,ro,bind {d} && exec {shlex.join(command)}"
        command = ["unshare", "-m", "sh", "-c", mount]
    result = subprocess.run(
        command,
        env={**clean, "PYTHONPATH": str(package_root), **env},
        cwd=program.parent,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    notices = [line for line in result.stderr.splitlines() if "compiling the model's kernels" in line]
    return [*result.stdout.splitlines(), *notices]


@pytest.fixture
def program(tmp_path: Path) -> Path:
    path = tmp_path / "work" / "compile_one_kernel.py"
    path.parent.mkdir()
    path.write_text(PROGRAM)
    return path


def test_the_first_compilation_says_so_once_and_the_next_process_loads_the_cache(tmp_path: Path, program: Path) -> None:
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    source, cache, *notices = run(program, ROOT, env)
    assert Path(source).is_relative_to(ROOT)
    assert len(notices) == 1 and str(tmp_path / "cache") in notices[0], notices  # it says where the cache goes
    assert Path(cache).is_relative_to(tmp_path / "cache")
    _, _, *notices = run(program, ROOT, env)
    assert notices == []  # loaded from the cache, not compiled


def test_a_read_only_install_caches_in_the_users_cache_directory(tmp_path: Path, program: Path) -> None:
    if os.geteuid() == 0 and shutil.which("unshare") is None:
        pytest.skip("running as root without unshare: no way to make a directory read-only for the test")
    install = tmp_path / "opt"
    shutil.copytree(ROOT / "magcath_ros", install / "magcath_ros", ignore=shutil.ignore_patterns("__pycache__"))
    for path in [install, *install.rglob("*")]:
        path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    home = tmp_path / "home"
    env = {"HOME": str(home), "XDG_CACHE_HOME": str(home / ".cache")}
    try:
        source, cache, *notices = run(program, install, env, read_only=install)
        assert Path(source).is_relative_to(install)  # the read-only copy was imported
        assert Path(cache).is_relative_to(home / ".cache"), cache  # not beside the read-only sources
        assert any(Path(cache).glob("linalg3.cross-*.nbi")), list(Path(cache).iterdir())
        assert not any((install / "magcath_ros").rglob("__pycache__"))
        assert len(notices) == 1
        _, _, *notices = run(program, install, env, read_only=install)
        assert notices == []  # the next process loads it from there
    finally:
        for path in [install, *install.rglob("*")]:
            path.chmod(path.stat().st_mode | stat.S_IWUSR)


def test_another_packages_compilation_is_not_announced(tmp_path: Path) -> None:
    program = tmp_path / "work" / "other.py"
    program.parent.mkdir()
    program.write_text(
        "import magcath_ros.model\nfrom numba import njit\n\n@njit\ndef twice(x):\n    return 2 * x\n\n"
        "print(twice(21))\n"
    )
    out, *notices = run(program, ROOT, {"NUMBA_CACHE_DIR": str(tmp_path / "cache")})
    assert out == "42" and notices == []


@pytest.mark.slow  # wall-clock heavy: .ci/run must stay under 8 min (python -m pytest -m slow)
def test_a_change_to_a_kernel_a_cached_kernel_calls_compiles_it_again(tmp_path: Path) -> None:
    """Numba keys a cache on the defining file only; a kernel that inlines another file's
    kernel (equilibrium.segment_frames calls so3.segment_map) must not keep the old code
    after that file changes."""
    copy = tmp_path / "src"
    shutil.copytree(ROOT / "magcath_ros", copy / "magcath_ros", ignore=shutil.ignore_patterns("__pycache__"))
    program = tmp_path / "work" / "frames.py"
    program.parent.mkdir()
    program.write_text(
        "import numpy as np\nfrom magcath_ros.model import equilibrium as eq\n"
        "f = eq.Frames(np.empty((2, 3, 3)), np.empty((2, 3)), np.empty((1, 3, 3)), np.empty((1, 3)))\n"
        "eq.segment_frames(np.zeros((1, 3)), np.ones(1), f)\nprint(f.p_base_node[-1].tolist())\n"
    )
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    out, *notices = run(program, copy, env)
    assert out == "[0.0, 0.0, 1.0]" and len(notices) == 1
    assert run(program, copy, env)[1:] == []  # unchanged: loaded
    so3 = copy / "magcath_ros" / "model" / "so3.py"
    so3.write_text(so3.read_text() + "\n# an edit elsewhere in the kernels\n")
    out, *notices = run(program, copy, env)
    assert out == "[0.0, 0.0, 1.0]" and len(notices) == 1  # compiled again, not the stale cache


def test_magcath_compile_loads_the_kernels_the_nodes_use(capsys: pytest.CaptureFixture[str]) -> None:
    """``magcath compile`` (here on the suite's warm cache: it loads what a first run would
    compile) exits 0, says where the cache is, and each kernel it used is in that cache."""
    from magcath_ros.cli import main
    from magcath_ros.commands.compile import _cached, _kernels

    assert main(["compile"]) == 0
    line = capsys.readouterr().out.strip()
    used = [k for k in _kernels() if k.stats.cache_hits or k.stats.cache_misses]
    assert used, line
    assert all(_cached(k) for k in used), [k.py_func.__qualname__ for k in used if not _cached(k)]
    assert all(str(k.stats.cache_path) in line for k in used), line
    modules = {k.py_func.__module__.split(".")[1] for k in used}
    assert modules == {"model", "imaging"}, modules  # the dynamics are in model


def test_magcath_compile_compiles_in_its_own_process_when_the_second_one_fails(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A second process that fails costs time, not kernels: ``_finish`` says so and returns
    no kernel names, so the first process compiles (here: loads) them all itself."""
    from concurrent.futures import Future

    from magcath_ros.commands.compile import _finish

    class Pool:
        shut = False

        def shutdown(self) -> None:
            Pool.shut = True

    failed: Future = Future()
    failed.set_exception(RuntimeError("no second process"))
    assert _finish((Pool(), failed)) == set()
    assert Pool.shut
    assert "the second process failed (RuntimeError('no second process')); compiling its kernels here" in (
        capsys.readouterr().err
    )
