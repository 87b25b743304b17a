"""Where numba keeps eleg's compiled kernels: one directory per version of eleg's source.

numba checks a cached kernel against its own file only, not against the files of the functions
it inlines, so a kernel could outlive a change to its callees. Keying the cache directory by a
hash of every source file means a changed tree never loads an old kernel. The hash covers
where the package lies too: numba files its kernels by their source's absolute path, so a second
checkout of the same tree compiles its own, and its directory must look cold to say so. Set
before numba is imported; a NUMBA_CACHE_DIR the user chose is left alone.
"""

import functools
import hashlib
import os
import types
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent


@functools.cache
def source_digest() -> str:
    """A short hash of where the package lies and of every .py file in it (paths, contents),
    once per process."""
    h = hashlib.sha256(str(PACKAGE).encode())
    for path in sorted(PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(PACKAGE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return root / "eleg" / f"kernels-{source_digest()}"


def configure() -> None:
    os.environ.setdefault("NUMBA_CACHE_DIR", str(cache_dir()))


def is_cold() -> bool:
    """Whether no kernel is cached yet for this source tree (numba's index files, `*.nbi`):
    the next command compiles the model first."""
    directory = Path(os.environ.get("NUMBA_CACHE_DIR") or cache_dir())
    return not directory.is_dir() or next(directory.rglob("*.nbi"), None) is None


def compiled_call(dispatcher, *args):
    """`dispatcher` compiled (or loaded from the cache) for the types of `args`, as a callable
    that skips numba's type dispatch, which for a tuple of many arrays costs several times the
    call itself: for calls made every tick with arguments whose types never change. Only call
    it with arguments of those same types."""
    from numba import typeof

    signature = tuple(typeof(a) for a in args)
    dispatcher.compile(signature)
    overload = dispatcher.overloads.get(signature)
    return getattr(overload, "entry_point", dispatcher)


def interpreted(kernel):
    """A numba kernel as plain Python: its own source run by the interpreter, every kernel it
    calls interpreted too. For calls made once per run (the rest state's solve), where the
    first compile would cost seconds and the interpreted call costs milliseconds."""
    from numba.core.dispatcher import Dispatcher

    if kernel in _interpreted:
        return _interpreted[kernel]
    f = kernel.py_func
    scope = dict(f.__globals__)
    function = types.FunctionType(f.__code__, scope, f.__name__, f.__defaults__, f.__closure__)
    function.__doc__ = f.__doc__
    _interpreted[kernel] = function
    for name, value in f.__globals__.items():
        if isinstance(value, Dispatcher):
            scope[name] = interpreted(value)
    return function


_interpreted: dict = {}
