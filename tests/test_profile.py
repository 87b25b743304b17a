"""The motion profile: segment timing, smoothness, the ellipse, and the inverse kinematics."""

import numpy as np
import pytest
from conftest import config_and_profile

from eleg_cli.control.profile import (
    Precomputed,
    hip_path,
    inverse_kinematics,
    references_for,
    sample_references,
)


@pytest.fixture(scope="module")
def eleg140():
    config, profile = config_and_profile("mono")
    return config, profile, sample_references(profile, 1e-3, 0.35, 0.35)


def test_profile_lasts_140_s_with_the_paper_segments(eleg140):
    _, profile, refs = eleg140
    assert profile.duration_s == pytest.approx(140.0)
    assert refs.t_s.size == 140000
    starts = list(np.round(refs.segment_starts_s, 6))
    for t in (0, 5, 8, 15, 18, 25, 28, 33, 36, 43, 47, 54, 57, 64, 67, 74, 80, 120, 124):
        assert t in starts


def test_poses_are_reached_and_held(eleg140):
    _, _, refs = eleg140
    at = {t: refs.hip_m[int(t * 1000)] for t in (0, 10, 20, 30, 40, 50, 60, 70, 130)}
    assert np.allclose(at[0], [0.010, 0.650])
    assert np.allclose(at[10], [0.010, 0.500])
    assert np.allclose(at[20], [0.020, 0.400])
    assert np.allclose(at[40], [0.080, 0.550])
    assert np.allclose(at[50], [-0.040, 0.550])
    assert np.allclose(at[60], [0.010, 0.680])
    assert np.allclose(at[130], [0.010, 0.650])


def test_ellipse_between_80_and_120_s(eleg140):
    _, _, refs = eleg140
    k = np.arange(80000, 120000)
    t = refs.t_s[k]
    w = np.pi / 4
    assert np.allclose(refs.hip_m[k, 0], 0.035 + 0.105 * np.sin(w * t), atol=1e-9)
    assert np.allclose(refs.hip_m[k, 1], 0.5355 + 0.147 * np.sin(w * t + np.pi / 8), atol=1e-9)


def test_path_is_smooth_across_segment_boundaries(eleg140):
    _, profile, _ = eleg140
    t, pos, vel, _, _ = hip_path(profile, 1e-3)
    # no jumps in position or velocity anywhere: consecutive samples differ by O(Ts)
    assert np.abs(np.diff(pos, axis=0)).max() < 1e-3 * 0.5
    assert np.abs(np.diff(vel, axis=0)).max() < 1e-3 * 2.0
    # the velocity is the derivative of the position
    assert np.allclose(np.gradient(pos[:, 0], t), vel[:, 0], atol=2e-4)


def test_inverse_kinematics_matches_the_model_formula_and_forward_kinematics(eleg140):
    _, _, refs = eleg140
    q = refs.q_ref_rad
    l2 = l3 = 0.35
    h = refs.hip_m
    r = np.hypot(h[:, 0], h[:, 1])
    beta, alpha = np.arctan2(-h[:, 0], h[:, 1]), np.arccos(r / (l2 + l3))
    assert np.allclose(q[:, 0], beta - alpha)
    assert np.allclose(q[:, 1], 2 * alpha)
    assert np.allclose(q.sum(axis=1), 0.0)  # trunk upright
    u = lambda phi: np.column_stack([-np.sin(phi), np.cos(phi)])  # noqa: E731
    assert np.allclose(l2 * u(q[:, 0]) + l3 * u(q[:, 0] + q[:, 1]), h)
    dt = 1e-3
    assert np.allclose(np.gradient(q[:, 1], dt), refs.qd_ref_radps[:, 1], atol=2e-3)


def test_unreachable_hip_is_refused():
    with pytest.raises(ValueError, match="out of reach"):
        inverse_kinematics(np.array([[0.0, 0.75]]), np.zeros((1, 2)), 0.35, 0.35)


def test_precomputed_references_are_the_streams_chunks_bit_for_bit():
    """run-hardware slices references computed up front; they must be those a chunked
    simulation computes, in every chunk, the profile's end clipped the same way."""
    config, profile = config_and_profile("mono")
    stream = references_for(config, profile, 7.5)
    computed = Precomputed(stream)
    assert computed.n_ticks == stream.n_ticks == 7500
    for k0 in range(0, 8000, 2000):
        a, b = stream.chunk(k0, k0 + 2000), computed.chunk(k0, k0 + 2000)
        for field in ("t_s", "hip_m", "q_ref_rad", "qd_ref_radps", "segment_starts_s"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
            assert getattr(b, field).flags.c_contiguous  # what the compiled tick is typed for
        assert a.segment_labels == b.segment_labels
    assert computed.chunk(7000, 9000).t_s.size == 500
