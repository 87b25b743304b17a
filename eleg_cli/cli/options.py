"""Options several commands share, so they read and behave the same everywhere."""

from pathlib import Path

import click


def config_options(example_set: str):
    """--config and --set, as every command that builds a leg from a config takes them."""

    def decorate(f):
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
            help="A config name in configs/ (sea, mono, bi) or a path to a TOML file.",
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
