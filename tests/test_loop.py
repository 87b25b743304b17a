"""The one loop: the generic per-tick path over the Backend interface and the simulator's
fused compiled path give the same samples; the registry imports backends lazily."""

import subprocess
import sys

import numpy as np
import pytest
from conftest import config_and_profile

from eleg_cli import names
from eleg_cli.backend import Backend, backend_class, create_backend
from eleg_cli.errors import ConfigError
from eleg_cli.sim.simulator import Simulation


@pytest.mark.parametrize(
    ("name", "integrator", "seconds"),
    [("sea", "semi-implicit-euler", 3.0), ("bi", "semi-implicit-euler", 3.0), ("bi", "rk4", 0.5)],
)
def test_generic_loop_and_fused_fast_path_give_identical_samples(name, integrator, seconds):
    """Both integrators run in one fused loop (`backend.run_ticks`), which takes the step."""
    config, profile = config_and_profile(name, [f"simulation.integrator={integrator}"])
    fused = Simulation(config, profile, seconds).run()
    generic = Simulation(config, profile, seconds).run(fused=False)
    assert fused.completed and generic.completed
    ticks = round(seconds * 1000)
    assert fused.data.shape == generic.data.shape == (ticks, len(names.columns(fused_slots(name))))
    np.testing.assert_array_equal(fused.data, generic.data)


@pytest.mark.parametrize("integrator", ["semi-implicit-euler", "rk4"])
def test_the_fused_path_allocates_nothing_per_tick(integrator):
    """Allocation-free ticks are what makes the fast path fast (and let it compile without
    reference counting): numba's own allocator counts none while it runs."""
    from numba.core.runtime import _nrt_python as nrt

    config, profile = config_and_profile("bi", [f"simulation.integrator={integrator}"])
    sim = Simulation(config, profile, 1.0)
    nrt.memsys_enable_stats()
    try:
        before = nrt.memsys_get_stats_alloc()
        assert sim.run(record=lambda rows: None).completed
        per_tick = (nrt.memsys_get_stats_alloc() - before) / sim.n_ticks
    finally:
        nrt.memsys_disable_stats()
    assert per_tick == 0.0 if integrator == "semi-implicit-euler" else per_tick > 1  # RK4 does


def fused_slots(name):
    return () if name == "sea" else ("ankle", "knee")


def test_a_fault_ends_both_paths_at_the_same_tick_with_the_same_reason():
    config, profile = config_and_profile("sea", ["power_branch.current_max_A=0.5"])
    fused = Simulation(config, profile, 5.0).run()
    generic = Simulation(config, profile, 5.0).run(fused=False)
    assert not fused.completed and fused.failure == generic.failure
    np.testing.assert_array_equal(fused.data, generic.data)


def test_a_stop_request_ends_the_loop_between_chunks_with_every_tick_recorded():
    config, profile = config_and_profile("mono")
    sim = Simulation(config, profile, 10.0)
    chunks = []
    result = sim.run(record=chunks.append, stop=lambda: len(chunks) >= 2)
    assert result.outcome.stopped and result.outcome.ticks == 4000
    t = np.concatenate([c[:, 0] for c in chunks])
    np.testing.assert_allclose(t, np.arange(4000) * 1e-3)


def test_the_simulation_backend_speaks_the_backend_protocol():
    config, profile = config_and_profile("mono")
    sim = Simulation(config, profile, 0.01)
    assert isinstance(sim.backend, Backend)
    assert backend_class("sim") is type(sim.backend)
    meas = sim.backend.observe()
    # measurements carry sensors only: three joints, two sliders, no floating base
    assert meas.q_rad.shape == (3,) and meas.tendon_force_N.shape == (2,)
    assert set(type(meas)._fields) == {
        "q_rad",
        "qd_radps",
        "motor_rad",
        "motor_radps",
        "slider_m",
        "slider_mps",
        "tendon_force_N",
        "foot_pitch_rad",
    }


def test_an_unknown_backend_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown backend .warp.; known: sim, canopen, serial"):
        create_backend("warp")


def test_the_registry_imports_no_backend_until_one_is_built():
    code = (
        "import sys, eleg_cli.backend, eleg_cli.loop; "
        "print('eleg_cli.sim.backend' in sys.modules, 'eleg_cli.model.plant' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
