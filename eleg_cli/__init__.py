"""eleg: design, simulate, run and compare compliantly actuated legs (the eLeg)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("eleg")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from eleg_cli import kernel_cache  # noqa: E402

kernel_cache.configure()
