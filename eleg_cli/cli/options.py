"""Options several commands share, so they read and behave the same everywhere."""

import math
from pathlib import Path

import click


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
