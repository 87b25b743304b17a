"""The rest state kept on disk: the same bits as the solve, solved again whenever an input
changes, and a cache that cannot be used costs only the solve."""

import os
import subprocess
import sys

import numpy as np
import pytest

from eleg_cli.config.loader import load_config
from eleg_cli.model import equilibrium
from eleg_cli.model.params import actuator_params, leg_params
from eleg_cli.sim import rest_cache

POSE = np.array([-0.1, 0.3, -0.2])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setattr(rest_cache, "cache_dir", lambda: tmp_path)
    return tmp_path / "rest-states"


@pytest.fixture(params=["mono", "bi"])
def leg(request):
    config, _ = load_config(request.param, [])
    return leg_params(config), actuator_params(config), config.control.pretension.range_margin_m


def test_a_kept_rest_state_is_the_solved_one_to_the_bit(cache, leg):
    solved, _ = equilibrium.rest_state(POSE, *leg)
    first, _ = rest_cache.rest_state(POSE, *leg)
    (kept,) = cache.iterdir()
    again, velocities = rest_cache.rest_state(POSE, *leg)
    assert first.tobytes() == solved.tobytes() == again.tobytes()
    assert np.load(kept).tobytes() == solved.tobytes()
    assert velocities.shape == again.shape and not velocities.any()


def test_any_changed_input_is_solved_again(cache, leg):
    lp, ap, margin = leg
    rest_cache.rest_state(POSE, lp, ap, margin)
    heavier = lp._replace(masses=lp.masses * 1.01)
    for pose, lp_, margin_ in ((POSE + 1e-9, lp, margin), (POSE, heavier, margin),
                               (POSE, lp, margin + 1e-4)):  # fmt: skip
        pos, _ = rest_cache.rest_state(pose, lp_, ap, margin_)
        assert pos.tobytes() == equilibrium.rest_state(pose, lp_, ap, margin_)[0].tobytes()
    assert len(list(cache.iterdir())) == 4


def test_a_torn_or_foreign_entry_is_solved_again_and_replaced(cache, leg):
    solved, _ = equilibrium.rest_state(POSE, *leg)
    rest_cache.rest_state(POSE, *leg)
    (kept,) = cache.iterdir()
    for garbage in (kept.read_bytes()[:40], b"not numpy", b""):
        kept.write_bytes(garbage)
        assert rest_cache.rest_state(POSE, *leg)[0].tobytes() == solved.tobytes()
        assert np.load(kept).tobytes() == solved.tobytes()
    np.save(kept, np.full_like(solved, np.nan))  # readable, but no rest state
    assert rest_cache.rest_state(POSE, *leg)[0].tobytes() == solved.tobytes()


def test_a_cache_that_cannot_be_written_costs_only_the_solve(cache, leg):
    cache.write_text("a file where the cache's directory goes")  # as unwritable, even for root
    assert rest_cache.rest_state(POSE, *leg)[0].tobytes() == (
        equilibrium.rest_state(POSE, *leg)[0].tobytes()
    )
    assert cache.is_file()


def test_a_leg_that_has_no_rest_state_is_refused_every_time_and_never_kept(cache, leg):
    lp, ap, margin = leg
    floating = lp._replace(contact_stiffness=-lp.contact_stiffness)
    for _ in range(2):
        with pytest.raises(ValueError, match="no static foot equilibrium"):
            rest_cache.rest_state(POSE, floating, ap, margin)
    assert not cache.exists()


def test_a_rest_state_beyond_floats_is_returned_as_solved_and_never_kept(cache, leg):
    lp, ap, margin = leg
    soft = ap._replace(pb_stiffness=ap.pb_stiffness * 1e-320)  # motors at ±inf
    with np.errstate(over="ignore", divide="ignore"):
        pos, _ = rest_cache.rest_state(POSE, lp, soft, margin)
        solved, _ = equilibrium.rest_state(POSE, lp, soft, margin)
    assert not np.isfinite(pos).all() and pos.tobytes() == solved.tobytes()
    assert not cache.exists()


def test_a_second_run_of_a_leg_imports_no_solver(tmp_path):
    """What the cache is for: a fresh interpreter that builds a leg solved before never imports
    scipy.optimize (half a second of a warm `simulate`), and has the same state."""
    probe = (
        "import sys\n"
        "from eleg_cli.config.loader import load_config\n"
        "from eleg_cli.sim.backend import SimBackend\n"
        "config, _ = load_config('mono', [])\n"
        "backend = SimBackend(config, (-0.1, 0.3, -0.2))\n"
        "print('scipy.optimize' in sys.modules, backend.pos.tobytes().hex())\n"
    )
    kernels = os.environ.get("NUMBA_CACHE_DIR") or str(rest_cache.cache_dir())
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path), "NUMBA_CACHE_DIR": kernels}
    runs = [
        subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env)
        for _ in range(2)
    ]
    assert all(r.returncode == 0 for r in runs), runs[-1].stderr
    (solved, first), (imported, second) = (r.stdout.split() for r in runs)
    assert (solved, imported) == ("True", "False") and first == second
    assert list(tmp_path.glob("eleg/kernels-*/rest-states/*.npy"))
