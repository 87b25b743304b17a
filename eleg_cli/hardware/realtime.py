"""What a 1 kHz loop in Python needs from the interpreter: no garbage-collector pauses.

A full collection of a process holding numpy, pyarrow and numba takes milliseconds, several
control periods. The loops allocate no reference cycles per tick, so collecting is switched off
for their duration (after one collection, with the survivors frozen out of later ones).
"""

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def without_gc_pauses() -> Iterator[None]:
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()
