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


def cluster_options(workers_default: str):
    """--scheduler and --workers: where Dask runs a command's simulations (sweep, identify)."""

    def decorate(f):
        f = click.option(
            "--workers",
            type=click.IntRange(1, 1024),
            default=None,
            help=f"Worker processes of the local cluster [default: {workers_default}].",
        )(f)
        return click.option(
            "--scheduler",
            default=None,
            metavar="ADDRESS",
            help="An existing Dask scheduler (tcp://host:8786) [default: a local cluster].",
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


def live_address(ctx, param, value):
    """--live: PORT or HOST:PORT, checked for form here and for a free port by the command."""
    if value is None:
        return None
    from eleg_cli.store.live import LiveError, parse_address  # when asked: foxglove is slow

    try:
        return parse_address(value)
    except LiveError as e:
        raise click.BadParameter(str(e).removeprefix("--live: ")) from None


def live_rate(ctx, param, value):
    """--live-rate: a finite rate in Hz in (0, 1000]."""
    if value is not None and not (math.isfinite(value) and 0 < value <= 1000):
        raise click.BadParameter(f"expected a rate in Hz in (0, 1000], got {value}")
    return value


def live_options(f):
    """--live and --live-rate: watch the run in Foxglove as it goes."""
    f = click.option(
        "--live-rate",
        "live_rate_hz",
        type=float,
        default=None,
        metavar="HZ",
        callback=live_rate,
        help="How often each live topic carries a row [default: 50].",
    )(f)
    return click.option(
        "--live",
        "live",
        default=None,
        metavar="[HOST:]PORT",
        callback=live_address,
        help="Serve the run as it goes over the Foxglove WebSocket protocol (open "
        "ws://HOST:PORT in Foxglove); PORT alone listens on 127.0.0.1. Read-only: a viewer "
        "cannot command anything.",
    )(f)


def serve_live(live, live_rate_hz):
    """The LiveAddress of --live/--live-rate, its port checked free before anything is made;
    None without --live. Says where to connect, and warns when it listens beyond loopback."""
    if live is None:
        if live_rate_hz is not None:
            raise click.UsageError("--live-rate needs --live")
        return None
    from dataclasses import replace

    from eleg_cli.store.live import check_free

    if live_rate_hz is not None:
        live = replace(live, rate_hz=live_rate_hz)
    check_free(live)
    if not live.is_loopback:
        click.echo(
            f"eleg: warning: --live {live.host} serves the run to every host that reaches it "
            "(read-only); PORT alone keeps it on this machine",
            err=True,
        )
    click.echo(f"eleg: live at {live.url} (Foxglove: open a connection to it)", err=True)
    return live


def pace(ctx, param, value):
    """--pace: a finite factor > 0 of real time."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"expected a finite factor of real time > 0, got {value}")
    return value
