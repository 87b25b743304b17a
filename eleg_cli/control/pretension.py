"""Gradient-descent pretension control of the energy storage branches (MODEL.md 5.4)."""

from numba import njit


@njit(cache=True, inline="always")
def update_pretension(
    p_ref,
    torque_err,
    q_joints,
    topology,
    k_hat,
    weights,
    gain,
    period_s,
    min_elongation,
    p_lo,
    p_hi,
):
    """One descent step on f(p) = ½ eᵀ W e in place: p_ref ← p_ref − Ts γ K̂ T W e.

    The tendons are treated as taut (so a slack one is pulled back when needed). The stored
    p_ref is then clamped (anti-windup): never commanded slack, Δ ≥ Δ_min, and inside
    [p_lo, p_hi], the range already shrunk by its margin.
    """
    for e in range(p_ref.shape[0]):
        grad = 0.0
        stretch = 0.0
        for j in range(topology.shape[1]):
            grad += topology[e, j] * weights[j] * torque_err[j]
            stretch += topology[e, j] * q_joints[j]
        p_ref[e] -= period_s * gain * k_hat[e] * grad
        p_ref[e] = max(p_ref[e], -stretch + min_elongation)
        p_ref[e] = min(max(p_ref[e], p_lo[e]), p_hi[e])
    return p_ref
