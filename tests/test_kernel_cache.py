"""A changed source tree never loads an old compiled kernel: the numba cache directory is keyed
by a hash of every source file (numba itself checks only the file of the kernel, not the files
of what it inlines). Checked in fresh interpreters on a copy of the package."""

import importlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import children, wait_until, wait_until_gone

import eleg_cli
from eleg_cli import kernel_cache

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


def test_an_interpreted_kernel_computes_what_the_compiled_one_does():
    """`interpreted` runs a kernel's own source in Python, with the kernels it calls
    interpreted too: the same numbers, to the last bit here."""
    import numpy as np
    from conftest import config_and_profile

    from eleg_cli.kernel_cache import interpreted
    from eleg_cli.model import actuators, leg
    from eleg_cli.model.params import actuator_params, leg_params

    config, _ = config_and_profile("bi")
    lp, ap = leg_params(config), actuator_params(config)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-0.6, 0.6, (20, 6)):
        qd = rng.uniform(-2.0, 2.0, 6)
        np.testing.assert_array_equal(
            interpreted(leg.gravity_force)(q, lp), leg.gravity_force(q, lp)
        )
        for got, want in zip(
            interpreted(leg.contact_points)(q, qd, lp), leg.contact_points(q, qd, lp), strict=True
        ):
            np.testing.assert_array_equal(got, want)
        args = (q[:2], qd[:2], ap.tendon_stiffness, ap.tendon_damping)
        F = interpreted(actuators.tendon_forces)(*args)
        np.testing.assert_array_equal(F, actuators.tendon_forces(*args))
        np.testing.assert_array_equal(
            interpreted(actuators.esb_joint_torques)(F, ap.topology),
            actuators.esb_joint_torques(F, ap.topology),
        )


def test_building_a_simulated_leg_compiles_nothing():
    """Its rest state is solved once per run, interpreted: on a cold cache those kernels
    would cost a first run 2 s of compiling (issue 27). A fresh interpreter, so that no other
    test's compile counts."""
    probe = (
        "import json\n"
        "from numba.core.dispatcher import Dispatcher\n"
        "from eleg_cli.config.loader import load_config\n"
        "from eleg_cli.model import actuators, leg, plant, smallmath\n"
        "from eleg_cli.sim.backend import SimBackend\n"
        "config, _ = load_config('bi', [])\n"
        "backend = SimBackend(config, (0.0, 0.3, -0.3))\n"
        "assert backend.pretension_m.shape == (2,)\n"
        "print(json.dumps([n for m in (actuators, leg, plant, smallmath)\n"
        "    for n, f in vars(m).items() if isinstance(f, Dispatcher) and f.signatures]))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


KERNEL = """from numba import njit


@njit(cache=True)
def twice(x):
    return 2.0 * x


@njit(cache=True)
def double_into(x, out):
    if x[0] < 0.0:
        raise ValueError("a negative x")
    out[0] = 2.0 * x[0]


@njit(cache=True)
def apply(x, out, f):
    f(x, out)
"""


@pytest.fixture
def aside_kernel(tmp_path, monkeypatch):
    """A cached kernel in a module of its own, on an empty cache that a child process of this
    one finds too."""
    import numba.core.config

    name = f"aside_kernel_{tmp_path.name}"
    (tmp_path / f"{name}.py").write_text(KERNEL)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(numba.core.config, "CACHE_DIR", str(tmp_path / "cache"))
    yield importlib.import_module(name)
    sys.modules.pop(name)


def test_a_kernel_compiled_aside_is_the_child_s_compile_loaded(aside_kernel):
    kernel_cache.compile_aside(aside_kernel.twice, 1.5)
    assert aside_kernel.twice(1.5) == 3.0  # waits for the child, then loads its kernel
    stats = aside_kernel.twice.stats
    assert (stats.cache_hits.total(), stats.cache_misses.total()) == (1, 0)
    assert "compile" not in vars(aside_kernel.twice)  # numba's own compile again


def test_a_child_that_fails_leaves_the_compile_to_the_command(aside_kernel, monkeypatch):
    monkeypatch.setattr(kernel_cache, "CHILD", "import sys; sys.exit(3)")
    kernel_cache.compile_aside(aside_kernel.twice, 1.5)
    assert aside_kernel.twice(1.5) == 3.0
    stats = aside_kernel.twice.stats
    assert (stats.cache_hits.total(), stats.cache_misses.total()) == (0, 1)  # compiled here


def test_a_kernel_compiled_already_starts_no_child(aside_kernel, monkeypatch):
    monkeypatch.setattr(kernel_cache, "_start_child", lambda: pytest.fail("a child started"))
    aside_kernel.twice(1.0)
    kernel_cache.compile_aside(aside_kernel.twice, 1.5)
    assert "compile" not in vars(aside_kernel.twice)


def test_a_killed_first_run_takes_its_compiling_child_with_it(tmp_path):
    """A first `simulate` compiles in two processes (kernel_cache.compile_aside); killed, it
    leaves neither behind, nor a run directory."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # empty: nothing compiled yet
    eleg = str(Path(sys.executable).with_name("eleg"))
    args = ["simulate", "--config", "mono", "--duration", "0.01", "--out", str(tmp_path / "runs")]
    proc = subprocess.Popen([eleg, *args], env=env, stderr=subprocess.PIPE)
    wait_until(lambda: children(proc.pid), proc, "its compiling child started")
    helpers = children(proc.pid)
    proc.kill()
    proc.communicate()
    assert wait_until_gone(helpers) == set()
    assert not list((tmp_path / "runs").glob("*"))


def test_a_kernel_compiles_against_its_callee_s_signature_alone(aside_kernel):
    """`compile_with_callee` compiles the kernel before it asks for the callee (on a first run
    the child compiles the callee meanwhile); a call then passes the callee and compiles
    nothing more, and a call with other types is refused rather than compiled."""
    import numpy as np

    m, x, out = aside_kernel, np.ones(1), np.zeros(1)
    kernels_when_the_callee_compiles = []

    def callee_compile(signature):
        kernels_when_the_callee_compiles.append(len(m.apply.overloads))
        del m.double_into.compile
        return m.double_into.compile(signature)

    m.double_into.compile = callee_compile
    kernel_cache.compile_with_callee(m.apply, (x, out), m.double_into, (x, out))
    assert kernels_when_the_callee_compiles == [1]
    m.apply(x, out, m.double_into)
    assert out[0] == 2.0
    assert (len(m.apply.overloads), len(m.double_into.overloads)) == (1, 1)
    with pytest.raises(TypeError):
        m.apply(np.ones(1, dtype=np.int64), out, m.double_into)
    with pytest.raises(ValueError, match="a negative x"):  # the callee's errors propagate
        m.apply(-x, out, m.double_into)


def test_a_callee_compiled_aside_is_loaded_and_a_warm_process_compiles_neither(aside_kernel):
    """The child compiles the callee under the signature the command loads it by, and so does
    the command: numba files a kernel under the signature it was asked for, and one asked for
    with its return type (as a first-class function's is) would miss the child's entry, and
    every warm run's."""
    import numpy as np

    m, x, out = aside_kernel, np.ones(1), np.zeros(1)
    kernel_cache.compile_aside(m.double_into, x, out)
    kernel_cache.compile_with_callee(m.apply, (x, out), m.double_into, (x, out))
    m.apply(x, out, m.double_into)
    callee = m.double_into.stats
    assert (callee.cache_hits.total(), callee.cache_misses.total()) == (1, 0)
    probe = (
        "import numpy as np\n"
        f"import {m.__name__} as m\n"
        "from eleg_cli import kernel_cache\n"
        "x, out = np.ones(1), np.zeros(1)\n"
        "kernel_cache.compile_with_callee(m.apply, (x, out), m.double_into, (x, out))\n"
        "m.apply(x, out, m.double_into)\n"
        "misses = (k.stats.cache_misses.total() for k in (m.apply, m.double_into))\n"
        "print(out[0], *misses)"
    )
    warm = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert warm.returncode == 0, warm.stderr
    assert warm.stdout.split() == ["2.0", "0", "0"]
