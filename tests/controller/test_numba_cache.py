"""numba's cache per source tree: a module moved under cached kernels recompiles instead of crashing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from controller import numba_cache

ROOT = Path(__file__).resolve().parents[2]

SHAPES = '''
from typing import NamedTuple


class Seg(NamedTuple):
    length_m: float
    mass_kg: float
'''
KERNEL = '''
from numba import njit


@njit(cache=True)
def moment(s):
    return s.length_m * s.mass_kg
'''
RUN = '''
import importlib, sys
sys.path.insert(0, {tree!r})
if {configure}:
    sys.path.insert(0, {root!r})
    from controller.numba_cache import configure
    configure(__import__("pathlib").Path({tree!r}) / "toy")
shapes = importlib.import_module(sys.argv[1])
from toy.kernel import moment
print(moment(shapes.Seg(1.5, 2.0)))
'''


def _toy(tmp_path: Path) -> Path:
    tree = tmp_path / "tree"
    (tree / "toy").mkdir(parents=True)
    (tree / "toy" / "__init__.py").write_text("")
    (tree / "toy" / "shapes.py").write_text(SHAPES)
    (tree / "toy" / "kernel.py").write_text(KERNEL)
    return tree


def _run(tmp_path: Path, tree: Path, module: str, configure: bool) -> subprocess.CompletedProcess:
    script = tmp_path / "run.py"
    script.write_text(RUN.format(tree=str(tree), root=str(ROOT), configure=configure))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env[numba_cache.BASE_ENV] = str(tmp_path / "cache")
    return subprocess.run([sys.executable, str(script), module], env=env, cwd=tmp_path, capture_output=True,
                          text=True, timeout=240)


def _move_shapes(tree: Path) -> None:
    # the kernel's own file is untouched: its stamp still matches its cache index
    (tree / "toy" / "shapes.py").rename(tree / "toy" / "forms.py")


def test_numba_default_cache_crashes_after_a_move(tmp_path):
    # the trap itself, so that the next test is known to test something
    tree = _toy(tmp_path)
    first = _run(tmp_path, tree, "toy.shapes", configure=False)
    assert first.returncode == 0 and first.stdout.strip() == "3.0", first.stderr
    _move_shapes(tree)
    second = _run(tmp_path, tree, "toy.forms", configure=False)
    assert second.returncode != 0 and "ModuleNotFoundError" in second.stderr


def test_cache_per_source_tree_recompiles_after_a_move(tmp_path):
    tree = _toy(tmp_path)
    first = _run(tmp_path, tree, "toy.shapes", configure=True)
    assert first.returncode == 0 and first.stdout.strip() == "3.0", first.stderr
    before = {p.name for p in (tmp_path / "cache" / "numba").iterdir()}
    _move_shapes(tree)
    second = _run(tmp_path, tree, "toy.forms", configure=True)
    assert second.returncode == 0 and second.stdout.strip() == "3.0", second.stderr
    after = {p.name for p in (tmp_path / "cache" / "numba").iterdir()}
    assert len(after - before) == 1, "the moved tree has a cache directory of its own"
    assert not list((tree / "toy").glob("__pycache__/*.nbi")), "nothing cached beside the sources"


def test_source_key_follows_paths_and_contents(tmp_path):
    tree = _toy(tmp_path) / "toy"
    k0 = numba_cache.source_key(tree)
    assert numba_cache.source_key(tree) == k0
    (tree / "data.json").write_text("{}")           # not source: no new compile
    assert numba_cache.source_key(tree) == k0
    (tree / "shapes.py").rename(tree / "forms.py")   # a move
    k1 = numba_cache.source_key(tree)
    (tree / "kernel.py").write_text(KERNEL + "\n")   # an edit
    assert len({k0, k1, numba_cache.source_key(tree)}) == 3


def test_the_package_configures_its_cache_on_import(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env |= {numba_cache.BASE_ENV: str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    code = "import os, numba, controller; print(os.environ['NUMBA_CACHE_DIR']); print(numba.config.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    expected = tmp_path / "cache" / "numba" / f"controller-{numba_cache.source_key(ROOT / 'controller')}"
    assert out.stdout.split() == [str(expected)] * 2 and expected.is_dir()


def test_stale_directories_of_other_trees_are_pruned(tmp_path, monkeypatch):
    monkeypatch.setenv(numba_cache.BASE_ENV, str(tmp_path / "cache"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    parent = tmp_path / "cache" / "numba"
    old, recent = parent / "toy-old", parent / "toy-recent"
    for d in (old, recent):
        d.mkdir(parents=True)
    os.utime(old, (0, 0))
    tree = _toy(tmp_path) / "toy"
    path = numba_cache.configure(tree)
    assert path is not None and path.is_dir() and os.environ["NUMBA_CACHE_DIR"] == str(path)
    assert not old.exists() and recent.exists()


def test_an_unwritable_base_leaves_numba_its_own_locations(tmp_path, monkeypatch):
    if os.geteuid() == 0:
        blocker = tmp_path / "file"   # root writes anywhere: a file where the directory should be
        blocker.write_text("")
        base = blocker / "cache"
    else:
        base = tmp_path / "ro"
        base.mkdir(mode=0o500)
    monkeypatch.setenv(numba_cache.BASE_ENV, str(base))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert numba_cache.configure(_toy(tmp_path) / "toy") is None
    assert "NUMBA_CACHE_DIR" not in os.environ


@pytest.fixture(autouse=True)
def _keep_this_process_cache():
    # configure() changes this process's numba config; put it back for the tests after these
    import numba

    before_env, before_cfg = os.environ.get("NUMBA_CACHE_DIR"), numba.config.CACHE_DIR
    yield
    if before_env is None:
        os.environ.pop("NUMBA_CACHE_DIR", None)
    else:
        os.environ["NUMBA_CACHE_DIR"] = before_env
    numba.config.CACHE_DIR = before_cfg

