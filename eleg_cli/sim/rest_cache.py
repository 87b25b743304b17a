"""The plant's rest state, kept on disk beside the compiled kernels: solving it imports
scipy.optimize (half a second, a quarter of a warm `simulate`) for a result that depends only on
the leg, its actuators, the first pose and the pretension margin. One small file per set of
those, named by a hash of them all, in the directory of this version of eleg's source
(kernel_cache), so that an entry never outlives a change to the inputs or to the code. A cache
that cannot be read or written costs the solve, never the run."""

import contextlib
import hashlib
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np

from eleg_cli.kernel_cache import cache_dir


def rest_state(q_joints, lp, ap, margin_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """`model.equilibrium.rest_state`: generalized positions and (zero) velocities of the plant
    at rest at these joint angles, solved once for each leg and pose, then read."""
    q_joints = np.asarray(q_joints, dtype=float)
    path = entry(q_joints, lp, ap, margin_m)
    kept = _kept(path)
    if kept is not None:
        return kept, np.zeros_like(kept)
    from eleg_cli.model.equilibrium import rest_state as solve

    pos, vel = solve(q_joints, lp, ap, margin_m)
    if not np.isfinite(pos).all():  # (a hostile config's): never read back, so not kept
        return pos, vel
    with contextlib.suppress(OSError):  # read-only or full: the next run solves it again
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, partial = tempfile.mkstemp(suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                np.save(f, pos, allow_pickle=False)
            os.replace(partial, path)  # whole or not at all, whatever runs at the same time
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(partial)
    return pos, vel


def _kept(path: Path) -> np.ndarray | None:
    """The positions kept at `path`; None if there are none yet, or they are unreadable, torn
    or not a rest state (then the state is solved again and the entry replaced)."""
    with contextlib.suppress(OSError, ValueError, EOFError):
        pos = np.load(path, allow_pickle=False)
        if pos.dtype == np.float64 and pos.ndim == 1 and np.isfinite(pos).all():
            return pos
    return None


def entry(q_joints: np.ndarray, lp, ap, margin_m: float) -> Path:
    """The file of this rest state: a hash of every input (the parameter tuples' fields and
    arrays, exactly)."""
    key = pickle.dumps((q_joints, tuple(lp), tuple(ap), float(margin_m)), protocol=5)
    return cache_dir() / "rest-states" / f"{hashlib.sha256(key).hexdigest()[:32]}.npy"
