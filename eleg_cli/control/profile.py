"""Motion profiles from data: hip paths (holds, quintic moves, ellipses) and joint references.

MODEL.md 6: every move is a quintic in hip space matching position, velocity and acceleration
at both ends; joint references come from two-link inverse kinematics with the trunk upright.
"""

from dataclasses import dataclass, replace

import numpy as np

from eleg_cli import names
from eleg_cli.config.schema import Config, EllipseSegment, HoldSegment, MoveSegment, Profile
from eleg_cli.control.safety import SafetyLimits, safety_limits
from eleg_cli.errors import ConfigError

CHECK_TICKS = 100_000  # references checked against the joint limits this many at a time


@dataclass(frozen=True)
class References:
    """Sampled references, one row per control tick (of a whole profile or of one chunk)."""

    t_s: np.ndarray  # (n,)
    hip_m: np.ndarray  # (n, 2) hip relative to the ankle
    q_ref_rad: np.ndarray  # (n, 3)
    qd_ref_radps: np.ndarray  # (n, 3)
    segment_starts_s: np.ndarray  # start time of each segment
    segment_labels: tuple[str, ...]


class ProfileError(ValueError):
    """A profile that cannot be followed (out of reach of the leg)."""


def _quintic(p0, v0, a0, p1, v1, a1, T):
    """Coefficients c0..c5 (per axis, shape (6, 2)) of the quintic joining two states in T s."""
    A = np.array(
        [[T**3, T**4, T**5], [3 * T**2, 4 * T**3, 5 * T**4], [6 * T, 12 * T**2, 20 * T**3]]
    )
    rhs = np.stack([p1 - p0 - v0 * T - 0.5 * a0 * T**2, v1 - v0 - a0 * T, a1 - a0])
    c345 = np.linalg.solve(A, rhs)
    return np.vstack([p0, v0, 0.5 * a0, c345])


def _poly_eval(c, tau):
    """Position, velocity, acceleration of polynomial coefficients c (6, 2) at local times tau."""
    powers = np.arange(6)
    tt = tau[:, None] ** powers[None, :]
    pos = tt @ c
    dc = c[1:] * powers[1:, None]
    vel = (tau[:, None] ** powers[None, :5]) @ dc
    ddc = dc[1:] * powers[1:5, None]
    acc = (tau[:, None] ** powers[None, :4]) @ ddc
    return pos, vel, acc


def _ellipse_eval(seg: EllipseSegment, tau):
    c, a, ph = (np.asarray(x, dtype=float) for x in (seg.center_m, seg.amplitude_m, seg.phase_rad))
    w = seg.angular_frequency_radps
    arg = w * tau[:, None] + ph[None, :]
    return c + a * np.sin(arg), a * w * np.cos(arg), -a * w * w * np.sin(arg)


def _segment_evaluator(profile: Profile, i: int, start_state):
    """A function tau ↦ (pos, vel, acc) for segment i entered with start_state."""
    seg = profile.segments[i]
    p0, v0, a0 = start_state
    if isinstance(seg, HoldSegment):
        return lambda tau: (
            np.broadcast_to(p0, (tau.size, 2)).copy(),
            np.zeros((tau.size, 2)),
            np.zeros((tau.size, 2)),
        )
    if isinstance(seg, EllipseSegment):
        return lambda tau: _ellipse_eval(seg, tau)
    assert isinstance(seg, MoveSegment)
    if seg.to is not None:
        target = (np.asarray(profile.poses[seg.to], dtype=float), np.zeros(2), np.zeros(2))
    else:
        nxt = profile.segments[i + 1]
        p1, v1, a1 = _ellipse_eval(nxt, np.zeros(1))
        target = (p1[0], v1[0], a1[0])
    c = _quintic(p0, v0, a0, *target, seg.duration_s)
    return lambda tau: _poly_eval(c, tau)


class ReferenceStream:
    """A profile's references at t = k·Ts, computed chunk by chunk so that memory does not grow
    with the profile's length. The segments (and each one's entry state) are set up once."""

    def __init__(
        self,
        profile: Profile,
        period_s: float,
        shank_m: float,
        thigh_m: float,
        duration_s: float | None = None,
    ):
        total = profile.duration_s if duration_s is None else min(duration_s, profile.duration_s)
        self.period_s = period_s
        self.n_ticks = int(round(total / period_s))
        self.shank_m, self.thigh_m = shank_m, thigh_m
        self.segments = []  # (start s, end s, evaluator)
        state = (np.asarray(profile.poses[profile.start], dtype=float), np.zeros(2), np.zeros(2))
        t0 = 0.0
        for i, seg in enumerate(profile.segments):
            evaluate = _segment_evaluator(profile, i, state)
            self.segments.append((t0, t0 + seg.duration_s, evaluate))
            pe, ve, ae = evaluate(np.array([seg.duration_s]))
            state = (pe[0], ve[0], ae[0])
            t0 += seg.duration_s
        self.segment_starts_s = np.array([s[0] for s in self.segments])
        self.segment_labels = tuple(_label(s) for s in profile.segments)

    def hip(self, k0: int, k1: int):
        """Times, hip positions and velocities (s, m, m/s) of ticks k0..k1−1."""
        t = np.arange(k0, k1) * self.period_s
        pos = np.empty((t.size, 2))
        vel = np.empty((t.size, 2))
        if t.size == 0:
            return t, pos, vel
        for t0, t1, evaluate in self.segments:
            if t1 - 1e-12 <= t[0] or t0 - 1e-12 > t[-1]:
                continue
            sel = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
            if sel.any():
                p, v, _ = evaluate(t[sel] - t0)
                pos[sel] = p
                vel[sel] = v
        return t, pos, vel

    def chunk(self, k0: int, k1: int) -> References:
        """The references of ticks k0..k1−1 (clipped to the profile's end)."""
        k1 = min(k1, self.n_ticks)
        t, hip, hip_vel = self.hip(k0, k1)
        q, qd = inverse_kinematics(hip, hip_vel, self.shank_m, self.thigh_m)
        return References(t, hip, q, qd, self.segment_starts_s, self.segment_labels)


def hip_path(profile: Profile, period_s: float, duration_s: float | None = None):
    """Hip position and velocity (m, m/s) at ticks t = k·Ts over the profile (or its first part)."""
    stream = ReferenceStream(profile, period_s, 1.0, 1.0, duration_s)
    t, pos, vel = stream.hip(0, stream.n_ticks)
    return t, pos, vel, stream.segment_starts_s, stream.segment_labels


def _label(seg) -> str:
    if seg.label:
        return seg.label
    if isinstance(seg, MoveSegment):
        return f"move to {seg.to}" if seg.to else "move onto the next segment"
    return seg.kind


def inverse_kinematics(hip_m, hip_vel_mps, shank_m: float, thigh_m: float):
    """Joint angles and rates (rad, rad/s) that put the hip at hip_m with the trunk upright.

    Two-link IK with the foot flat: q2 from the law of cosines, q1 = β − (shank's angle off the
    hip line), q3 = −(q1 + q2); rates from the inverse of the analytic Jacobian ∂h/∂(q1, q2).
    """
    hx, hy = hip_m[:, 0], hip_m[:, 1]
    r2 = hx**2 + hy**2
    cos_q2 = (r2 - shank_m**2 - thigh_m**2) / (2 * shank_m * thigh_m)
    bad = np.flatnonzero((cos_q2 > 1.0) | (cos_q2 < -1.0))
    if bad.size:
        k = bad[0]
        raise ProfileError(
            f"hip position ({hx[k]:.4f}, {hy[k]:.4f}) m is out of reach of the leg "
            f"(shank + thigh = {shank_m + thigh_m} m)"
        )
    q2 = np.arccos(cos_q2)
    beta = np.arctan2(-hx, hy)
    q1 = beta - np.arctan2(thigh_m * np.sin(q2), shank_m + thigh_m * np.cos(q2))
    q3 = -(q1 + q2)
    # h = l2 u(q1) + l3 u(q1 + q2), u(φ) = (−sin φ, cos φ)
    c1, s1 = np.cos(q1), np.sin(q1)
    c12, s12 = np.cos(q1 + q2), np.sin(q1 + q2)
    j11 = -shank_m * c1 - thigh_m * c12
    j12 = -thigh_m * c12
    j21 = -shank_m * s1 - thigh_m * s12
    j22 = -thigh_m * s12
    det = j11 * j22 - j12 * j21
    vx, vy = hip_vel_mps[:, 0], hip_vel_mps[:, 1]
    q1d = (j22 * vx - j12 * vy) / det
    q2d = (-j21 * vx + j11 * vy) / det
    q = np.column_stack([q1, q2, q3])
    qd = np.column_stack([q1d, q2d, -(q1d + q2d)])
    return q, qd


def sample_references(
    profile: Profile, period_s: float, shank_m: float, thigh_m: float, duration_s=None
) -> References:
    """Joint references at every control tick of the profile, all at once."""
    stream = ReferenceStream(profile, period_s, shank_m, thigh_m, duration_s)
    return stream.chunk(0, stream.n_ticks)


_FOLLOWABLE: set[tuple] = set()  # profiles, periods, lengths and limits already checked


def references_for(config: Config, profile: Profile, duration_s: float | None) -> ReferenceStream:
    """The profile's reference stream, refused if the leg cannot follow it anywhere (checked
    chunk by chunk, so that a long profile costs time here but no memory)."""
    try:
        refs = ReferenceStream(
            profile,
            config.simulation.control_period_s,
            config.leg.shank.length_m,
            config.leg.thigh.length_m,
            duration_s,
        )
        if refs.n_ticks == 0:
            period = config.simulation.control_period_s
            if duration_s is not None and duration_s < profile.duration_s:
                raise ConfigError(
                    "--duration",
                    f"{duration_s:g} s is shorter than one control period of config "
                    f"{config.name} (simulation.control_period_s = {period:g} s)",
                )
            raise ConfigError(
                f"profile {profile.name} on config {config.name}",
                f"the profile lasts {profile.duration_s:g} s, less than one control period "
                f"(simulation.control_period_s = {period:g} s)",
                key="segments",
            )
        budget = config.simulation.max_ticks
        if refs.n_ticks > budget:
            raise ConfigError(
                config.name,
                f"{refs.n_ticks:.3g} ticks ({refs.n_ticks * refs.period_s:.4g} s at "
                f"{refs.period_s:g} s per tick) exceed simulation.max_ticks = {budget:.3g}: "
                "shorten the profile or --duration, or raise the budget with --set",
                key="simulation.max_ticks",
            )
        limits = safety_limits(config)
        key = (
            profile.model_dump_json(),
            refs.period_s,
            refs.n_ticks,
            config.leg.shank.length_m,
            config.leg.thigh.length_m,
            tuple(np.concatenate([limits.q_min, limits.q_max])),
        )
        if key not in _FOLLOWABLE:  # a sweep's points share their profile: checked once
            where = f"profile {profile.name} on config {config.name}"
            for k0 in range(0, refs.n_ticks, CHECK_TICKS):
                chunk = refs.chunk(k0, k0 + CHECK_TICKS)
                check_inside_limits(chunk, limits, where)
            if len(_FOLLOWABLE) >= 256:
                _FOLLOWABLE.clear()
            _FOLLOWABLE.add(key)
    except ProfileError as e:
        where = f"profile {profile.name} on config {config.name}"
        raise ConfigError(where, f"{e} (leg.shank.length_m, leg.thigh.length_m)", "poses") from None
    return refs


def check_inside_limits(chunk: References, limits: SafetyLimits, where: str = "profile") -> None:
    """ConfigError at the first reference outside the joint limits (`where`: which profile on
    which config, for the message)."""
    for j, name in enumerate(names.JOINTS):
        lo, hi = limits.q_min[j], limits.q_max[j]
        bad = np.flatnonzero((chunk.q_ref_rad[:, j] < lo) | (chunk.q_ref_rad[:, j] > hi))
        if bad.size:
            k = bad[0]
            raise ConfigError(
                where,
                f"at t = {chunk.t_s[k]:.3f} s the {name} reference "
                f"{np.degrees(chunk.q_ref_rad[k, j]):.1f}° is outside its limits "
                f"[{np.degrees(lo):.1f}°, {np.degrees(hi):.1f}°] (the hip path through the "
                "leg's lengths leg.shank.length_m, leg.thigh.length_m)",
                key="leg.joint_limits_deg",
            )


def forward_kinematics(q_rad: np.ndarray, shank_m: float, thigh_m: float) -> np.ndarray:
    """Hip position relative to the ankle (m) of joint angles (n, 3): h = l2 u(q1) + l3 u(q1+q2),
    u(φ) = (−sin φ, cos φ), the inverse of `inverse_kinematics` for an upright trunk."""
    q1, q12 = q_rad[:, 0], q_rad[:, 0] + q_rad[:, 1]
    return np.column_stack(
        [
            -shank_m * np.sin(q1) - thigh_m * np.sin(q12),
            shank_m * np.cos(q1) + thigh_m * np.cos(q12),
        ]
    )


class StartRamp:
    """References that bring the leg from a measured pose, at rest, into the profile's first
    state: a quintic per joint in joint space (rest to the first pose's rate and acceleration
    zero), whose fastest joint peaks at `speed_radps` (and that lasts at least `min_s`). Its
    ticks run at t = −T … −Ts, so that the profile still starts at t = 0."""

    def __init__(
        self,
        q_from_rad: np.ndarray,
        first: References,
        period_s: float,
        shank_m: float,
        thigh_m: float,
        speed_radps: float,
        min_s: float = 1.0,
    ):
        q_to, qd_to = first.q_ref_rad[0], first.qd_ref_radps[0]
        peak = 1.875 * float(np.max(np.abs(q_to - q_from_rad)))  # a quintic's peak rate × T
        self.n_ticks = int(np.ceil(max(min_s, peak / speed_radps) / period_s))
        self.period_s = period_s
        self.duration_s = self.n_ticks * period_s
        self.shank_m, self.thigh_m = shank_m, thigh_m
        zero = np.zeros(3)
        self._c = _quintic(q_from_rad, zero, zero, q_to, qd_to, zero, self.duration_s)
        self.segment_starts_s = np.array([-self.duration_s])
        self.segment_labels = ("ramp from the measured pose",)

    def chunk(self, k0: int, k1: int) -> References:
        k1 = min(k1, self.n_ticks)
        tau = np.arange(k0, k1) * self.period_s
        q, qd, _ = _poly_eval(self._c, tau)
        hip = forward_kinematics(q, self.shank_m, self.thigh_m)
        t = tau - self.duration_s
        return References(t, hip, q, qd, self.segment_starts_s, self.segment_labels)


class Precomputed:
    """A stream's references computed for every tick at once, so that a chunk is a slice: a
    loop that must keep its deadline (hardware) cannot spend the millisecond that computing a
    chunk of 2000 ticks takes between two of its ticks. 140 s at 1 kHz hold 10 MB. Everything
    else (n_ticks, period_s, segments, lengths) is the stream's."""

    def __init__(self, stream: ReferenceStream | StartRamp):
        self.stream = stream
        self.all = stream.chunk(0, stream.n_ticks)

    def __getattr__(self, name: str):
        return getattr(self.stream, name)

    def chunk(self, k0: int, k1: int) -> References:
        a, s = self.all, slice(k0, min(k1, self.stream.n_ticks))
        return replace(
            a,
            t_s=a.t_s[s],
            hip_m=a.hip_m[s],
            q_ref_rad=a.q_ref_rad[s],
            qd_ref_radps=a.qd_ref_radps[s],
        )
