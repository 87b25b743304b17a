"""eleg: design, simulate, run and compare compliantly actuated legs (the eLeg)."""

from eleg_cli import kernel_cache

kernel_cache.configure()


def __getattr__(name: str):
    """`__version__`, looked up when first asked for: importlib.metadata costs 30 ms, and the
    `eleg` executable handles Ctrl-C only once this package is imported."""
    if name != "__version__":
        raise AttributeError(f"module 'eleg_cli' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        found = version("eleg")
    except PackageNotFoundError:  # running from a source tree that is not installed
        found = "0.0.0+unknown"
    globals()["__version__"] = found
    return found
