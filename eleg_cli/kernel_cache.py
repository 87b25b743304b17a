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


def compile_with_callee(kernel, args: tuple, callee, callee_args: tuple) -> None:
    """Compile `kernel` for the types of `args` followed by `callee` (a numba kernel that
    returns nothing) as a first-class function of `callee_args`' types, which a call then
    passes as its last argument; then compile (or load) `callee` for those types.

    The kernel compiles against the callee's signature alone, so that on a first run the two
    compile at once (the callee in compile_aside's child), and neither's code is compiled again
    into the other's. It calls the callee through a pointer with numba's own calling
    convention: as fast as a call by name, and the callee's errors propagate. `kernel` compiles
    only here, never on a call (numba's mode for explicit signatures): a call would otherwise
    compile a specialisation for the callee itself instead of taking it as a first-class
    function. `callee` is compiled by its arguments' types alone, as a call by name and
    compile_aside's child compile it: numba caches a kernel under the signature it was asked
    for, and a signature with its return type would be an entry of its own."""
    from numba import typeof
    from numba.core import types as numba_types

    callee_types = tuple(typeof(a) for a in callee_args)
    callee_type = numba_types.FunctionType(numba_types.none(*callee_types))
    signature = (*(typeof(a) for a in args), callee_type)
    if signature not in kernel.overloads:
        kernel.disable_compile(False)
        try:
            kernel.compile(signature)
        finally:
            kernel.disable_compile(bool(kernel.signatures))
    callee.compile(callee_types)


def is_cached(dispatcher) -> bool:
    """Whether numba's cache holds an index of `dispatcher`'s kernels (any signature); True
    where that cannot be told, so that nothing is compiled twice on a guess."""
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:  # a numba whose cache is laid out otherwise, or no cache at all
        return True


def compile_aside(dispatcher, *args) -> None:
    """Start compiling `dispatcher` for the types of `args` into the cache, in a child process
    on the other core, unless it is compiled or cached already; this process's first compile
    of it (its own, or a caller's that needs it) then waits for the child and loads the result.
    A first run compiles the integrator's step and the loop that calls it: with the step aside,
    the set-up and the loop's whole compile happen meanwhile (the loop takes the step as a
    first-class function, `compile_with_callee`). If the child fails, this process compiles the
    kernel itself."""
    global _compiler
    if dispatcher.overloads or "compile" in vars(dispatcher) or is_cached(dispatcher):
        return
    import pickle

    child, _compiler = _compiler or _start_child(), None
    if child is None:  # no process to be had: this one compiles it
        return
    f = dispatcher.py_func
    try:
        with child.stdin:
            pickle.dump((f.__module__, f.__qualname__, args), child.stdin)
    except BrokenPipeError:  # the child ended already: this process compiles it itself
        child.wait()
        return

    def compile_after_child(signature):
        del dispatcher.compile  # back to numba's own, which loads what the child cached
        child.wait()
        return dispatcher.compile(signature)

    dispatcher.compile = compile_after_child


def start_compiler() -> None:
    """Start `compile_aside`'s child now, at the start of a command that will compile on a
    cold cache: it imports numba and readies its compiler (about a second) while the command
    starts, and then waits for what to compile."""
    global _compiler
    _compiler = _compiler or _start_child()


_compiler = None  # the child `start_compiler` started, until `compile_aside` uses it

# the child: this very package (not one its working directory would put first), which it
# imports only once it dies with this process and ignores Ctrl-C (the command's to handle)
CHILD = (
    "import sys; sys.path.insert(0, {path!r}); "
    "from eleg_cli.child_process import die_with_parent; die_with_parent({pid}); "
    "from eleg_cli import kernel_cache; kernel_cache.compile_piped()"
)


def _start_child():
    """The child of `compile_aside`, None if the system will not start one."""
    import subprocess
    import sys

    try:
        return subprocess.Popen(
            [sys.executable, "-P", "-c", CHILD.format(path=str(PACKAGE.parent), pid=os.getpid())],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    except OSError:  # out of processes or memory: the command compiles on its own
        return None


def compile_piped() -> None:
    """The child of `compile_aside`: ready numba's compiler (its first compile in a process
    loads its typing and lowering tables), then compile the kernel named on stdin for its
    arguments; nothing if stdin closes first. Ends without the interpreter's teardown, which
    the command would wait for (0.3 s)."""
    import importlib
    import pickle
    import sys

    import numpy as np
    from numba import njit, typeof

    njit(lambda a: a[0] + 1.0)(np.zeros(1))
    try:
        module, name, args = pickle.load(sys.stdin.buffer)
    except EOFError:
        return
    kernel = getattr(importlib.import_module(module), name)
    try:
        kernel.compile(tuple(typeof(a) for a in args))
    except BaseException:
        os._exit(1)
    os._exit(0)  # the kernel is in the cache: the command need not wait for numba's teardown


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
