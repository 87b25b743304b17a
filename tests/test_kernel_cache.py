"""A changed source tree never loads an old compiled kernel: the numba cache directory is keyed
by a hash of every source file (numba itself checks only the file of the kernel, not the files
of what it inlines). Checked in fresh interpreters on a copy of the package."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import eleg_cli

PROBE = "import os, eleg_cli; print(eleg_cli.__file__); print(os.environ['NUMBA_CACHE_DIR'])"


def cache_dir_of(package_parent: Path, cache_home: Path) -> str:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(cache_home)
    probe = f"import sys; sys.path.insert(0, {str(package_parent)!r}); {PROBE}"  # before the
    out = subprocess.run(  # editable install's finder, which PYTHONPATH does not precede
        [sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True
    )
    imported, cache = out.stdout.split()
    assert imported.startswith(str(package_parent))  # the copy ran, not the installed tree
    return cache


def test_a_change_to_any_source_file_moves_the_kernel_cache(tmp_path):
    copy = tmp_path / "src"
    source = Path(eleg_cli.__file__).parent
    shutil.copytree(source, copy / "eleg_cli", ignore=shutil.ignore_patterns("__pycache__"))
    before = cache_dir_of(copy, tmp_path / "cache")
    assert before.startswith(str(tmp_path / "cache" / "eleg" / "kernels-"))
    assert cache_dir_of(copy, tmp_path / "cache") == before  # deterministic
    callee = copy / "eleg_cli" / "model" / "plant.py"  # inlined into the simulator's kernels
    original = callee.read_text()
    callee.write_text(original + "\n# changed\n")
    changed = cache_dir_of(copy, tmp_path / "cache")
    assert changed != before
    callee.write_text(original)
    assert cache_dir_of(copy, tmp_path / "cache") == before


def test_a_cache_directory_the_user_chose_is_left_alone(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "mine")}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.split()[-1] == str(tmp_path / "mine")


def test_two_checkouts_of_the_same_source_have_kernel_caches_of_their_own(tmp_path):
    """numba files kernels by their source's absolute path, so a second checkout of the same
    tree (a fresh clone beside the first) compiles its own: its cache must look cold, for the
    first run to say that it compiles."""
    source = Path(eleg_cli.__file__).parent
    for name in ("a", "b"):
        shutil.copytree(
            source, tmp_path / name / "eleg_cli", ignore=shutil.ignore_patterns("__pycache__")
        )
    a, b = (cache_dir_of(tmp_path / name, tmp_path / "cache") for name in ("a", "b"))
    assert a != b
    assert cache_dir_of(tmp_path / "a", tmp_path / "cache") == a
