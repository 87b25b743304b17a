"""Options several commands share, so they read and behave the same everywhere."""

import math
from pathlib import Path

import click


def _names_in(subdir: str, incomplete: str) -> list:
    """Shell completion: the TOML names in `subdir` of every configs directory, then paths."""
    from click.shell_completion import CompletionItem

    from eleg_cli.config.loader import config_dirs  # at completion time only

    found = sorted(
        {
            p.stem
            for d in config_dirs()
            for p in (d / subdir).glob("*.toml")
            if p.stem != "base" and p.stem.startswith(incomplete)
        }
    )
    return [CompletionItem(n) for n in found] + [CompletionItem(incomplete, type="file")]


def complete_config(ctx, param, incomplete):
    """Config names (sea, mono, bi, your own) for `--config`."""
    return _names_in(".", incomplete)


def complete_profile(ctx, param, incomplete):
    return _names_in("profiles", incomplete)


def complete_hardware(ctx, param, incomplete):
    return _names_in("hardware", incomplete)


def config_options(example_set: str):
    """--config, --config-dir and --set, as every command that builds a leg takes them."""

    def decorate(f):
        f = click.option(
            "--config-dir",
            "config_dirs",
            multiple=True,
            type=click.Path(file_okay=False, exists=True, path_type=Path),
            help="A directory of your own named configs, searched before ./configs and the "
            "shipped ones (repeatable; also $ELEG_CONFIG_PATH).",
        )(f)
        f = click.option(
            "--set",
            "overrides",
            multiple=True,
            metavar="KEY=VALUE",
            help=f"Override a config value, e.g. {example_set} (repeatable).",
        )(f)
        return click.option(
            "--config",
            "-c",
            "config_name",
            default="mono",
            show_default=True,
            shell_complete=complete_config,
            help="A config name (sea, mono, bi, or one in a --config-dir) or a TOML path.",
        )(f)

    return decorate


def output_options(json_help: str):
    """--out (where the run directory goes) and --json."""

    def decorate(f):
        f = click.option("--json", "as_json", is_flag=True, help=json_help)(f)
        return click.option(
            "--out",
            "out_root",
            type=click.Path(file_okay=False, path_type=Path),
            default=Path("runs"),
            show_default=True,
            help="Where the run directory is created.",
        )(f)

    return decorate


def finite_duration(ctx, param, value):
    """--duration: a finite number of seconds > 0 (click's FloatRange lets NaN and inf pass)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"expected a finite number of seconds > 0, got {value}")
    return value


def duration_option(help_text: str):
    return click.option(
        "--duration",
        type=float,
        default=None,
        callback=finite_duration,
        help=help_text,
    )


def window(ctx, param, value):
    """START END: finite, START < END."""
    start, end = value
    if not (math.isfinite(start) and math.isfinite(end) and start < end):
        raise click.BadParameter(f"expected finite START < END, got {start} {end}")
    return value


MAX_LABEL = 80


def valid_label(ctx, param, value):
    """--label: one printable line of at most MAX_LABEL characters."""
    if value is None:
        return value
    if not value.strip() or len(value) > MAX_LABEL or not value.isprintable():
        raise click.BadParameter(
            f"expected one printable line of 1 to {MAX_LABEL} characters, got {value!r}"
        )
    return value.strip()


def label_option(f):
    """--label: how tables and figures name the run (default: its config's name)."""
    return click.option(
        "--label",
        default=None,
        callback=valid_label,
        help="Name the run in analyze's tables and report's figures (default: the config's "
        "name, or the directory name where two runs share it).",
    )(f)


def log_rate(ctx, param, value):
    """--log-rate: a finite rate > 0 in Hz, or `tick` (every control tick: inf)."""
    if value.strip().lower() == "tick":
        return math.inf
    try:
        rate = float(value)
    except ValueError:
        rate = math.nan
    if not (math.isfinite(rate) and rate > 0):
        raise click.BadParameter(f"expected a rate in Hz > 0 or `tick`, got {value!r}")
    return rate


def log_rate_option(f):
    """--log-rate: how often the MCAP log's /eleg/* topics carry a row."""
    from eleg_cli.store.layout import SIGNALS_RATE_HZ

    return click.option(
        "--log-rate",
        "log_rate_hz",
        default=f"{SIGNALS_RATE_HZ:g}",
        show_default=True,
        metavar="HZ|tick",
        callback=log_rate,
        help="Rate of log.mcap's /eleg/* topics (the row that starts each period; `tick`: every "
        "tick, a 140 s log of 33 MB instead of 6 MB). samples.parquet always holds every tick.",
    )(f)
