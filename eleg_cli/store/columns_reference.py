"""The reference of every samples column, generated from eleg's signal vocabulary so that it
cannot drift: unit, MCAP topic, measured or truth, and the quantum it is stored on. The docs
site renders it (docs/hooks.py)."""

import numpy as np

from eleg_cli import names
from eleg_cli.store.resolution import FLOAT32, QUANTA


def samples_columns_table() -> str:
    """Every column of `samples.parquet` of a mono run (a bi run has the same names; SEA-only
    lacks the ESB columns): its unit, its MCAP topic, whether a real leg measures it, and the
    quantum it is stored on. A hardware run has the timing group in place of the truth."""
    slots = ("ankle", "knee")
    groups = names.signal_groups(slots, with_truth=True)
    groups += [g for g in names.signal_groups(slots, with_truth=False) if g.name == "timing"]
    rows = ["| column | unit | topic | kind | stored on |", "|---|---|---|---|---|"]
    rows.append(f"| `{names.TIME}` | s | every topic | time | float64, exact |")
    for g in groups:
        kind = "plant truth (simulation only)" if g.kind == names.TRUTH else "measured"
        if g.name == "timing":
            kind = "tick timing (hardware only)"
        for c in g.columns:
            unit = names.unit_of(c)
            quantum = QUANTA[unit][0]
            stored = "float32" if quantum == FLOAT32 else f"2^{int(np.log2(quantum))} {unit}"
            rows.append(f"| `{c}` | {unit} | `/eleg/{g.name}` | {kind} | {stored} |")
    return "\n".join(rows)
