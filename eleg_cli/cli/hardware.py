"""`eleg run-hardware` and `eleg emulate`: the controllers on a real or an emulated leg."""

import json
import math
import os
import select
import sys

import click

from eleg_cli.cli.errors import CliError, one_line
from eleg_cli.cli.options import (
    complete_hardware,
    complete_profile,
    config_options,
    duration_option,
    label_option,
    live_options,
    log_rate_option,
    output_options,
    serve_live,
)
from eleg_cli.cli.signals import signal_stop
from eleg_cli.errors import ConfigError, ElegError

FAULT_KINDS = (
    "silent",
    "emcy",
    "drive-fault",
    "spike",
    "bus-silent",
    "bus-off",
    "error-warning",
    "drop-every",
    "late",
    "reject-mapping",
    "stuck-fault",
    "refuse-enable",
    "identity",
    "no-heartbeat",
    "corrupt-every",
    "truncate-every",
)
BRIDGE = "bridge"  # the serial bridge itself, a target of identity and reject-mapping


def hardware_option(f):
    return click.option(
        "--hardware",
        "hardware_name",
        required=True,
        shell_complete=complete_hardware,
        help="The hardware config: a TOML path, or a name in configs/hardware "
        "(eleg-can, eleg-udp, eleg-slcan, eleg-virtual, eleg-serial).",
    )(f)


def profile_option(f):
    return click.option(
        "--profile",
        default=None,
        shell_complete=complete_profile,
        help="Motion profile (as for `eleg simulate`).",
    )(f)


@click.command("run-hardware")
@config_options("control.pretension.gain=1e-6")
@hardware_option
@profile_option
@duration_option("Run only the first DURATION seconds of the profile.")
@click.option(
    "--dry-run",
    is_flag=True,
    help="Commission and check everything (bus load, identities, PDO mapping, "
    "watchdogs, state machine up to Switched On), then stop without enabling.",
)
@click.option("--yes", is_flag=True, help="Enable the drives without asking.")
@click.option(
    "--step-locked",
    is_flag=True,
    help="Do not pace the loop: for an emulator started with --step-locked (tests).",
)
@output_options("Print one JSON object instead of text.")
@label_option
@log_rate_option
@live_options
def run_hardware_command(
    config_name,
    config_dirs,
    overrides,
    hardware_name,
    profile,
    duration,
    dry_run,
    yes,
    step_locked,
    out_root,
    as_json,
    label,
    log_rate_hz,
    live,
    live_rate_hz,
):
    """Run the profile on the leg with the same controllers as `eleg simulate`; writes the same
    run directory (`runs/<time>_<name>_hw/` or `_emulated/`).

    Exit codes: 0 completed (or a dry run that passed), 2 bad input or commissioning refused
    (nothing was enabled), 3 safety trip (limits, deflection, current), 4 communication
    (stale feedback, bus error, missed deadlines), 5 drive fault or EMCY, 130/143 stopped by
    SIGINT/SIGTERM (a controlled stop). Every trip ends in the controlled stop.

    \b
    Examples:
      eleg run-hardware --config mono --hardware eleg-can --dry-run
      eleg emulate --config mono --hardware eleg-udp &
      eleg run-hardware --config mono --hardware eleg-udp --yes
      eleg run-hardware --config mono --hardware eleg-serial --yes   # a serial bridge
      eleg run-hardware --config mono --hardware eleg-udp --yes --live 8765   # watch it
    """
    from eleg_cli.pipelines.run_hardware import HardwareOptions, RunSettings, run_hardware

    with signal_stop(as_json) as stop:
        try:
            from eleg_cli.config.loader import (
                load_config,
                load_hardware,
                load_profile,
                resolve_profile_path,
            )  # here: pydantic and the schema cost 40 ms of --help

            config, config_path = load_config(config_name, overrides, None, config_dirs)
            hw, hw_path = load_hardware(hardware_name, config_dirs)
            profile_def = load_profile(
                resolve_profile_path(config, config_path, profile, config_dirs)
            )
            arm = lambda run, n: stop.arm()  # noqa: E731 - signals now ask for a controlled stop
            settings = RunSettings(
                out_root, sys.argv, duration, label, log_rate_hz, stop, arm,
                live=serve_live(live, live_rate_hz),
            )  # fmt: skip
            options = HardwareOptions(dry_run, confirmation(hw, yes), step_locked)
            outcome = run_hardware(config, profile_def, hw, hw_path, settings, options)
        except ElegError as e:
            raise CliError(e) from None
    print_outcome(outcome, as_json, step_locked)
    if stop.signum is not None:
        raise click.exceptions.Exit(stop.exit_code)
    if outcome.exit_code:
        click.echo(f"Error: run {outcome.status}: {outcome.failure}", err=True)
        raise click.exceptions.Exit(outcome.exit_code)


def confirmation(hw, yes: bool):
    """The question asked before the drives are enabled (none with --yes, or for a config
    that does not ask); without a terminal to ask on, a refusal that names --yes."""

    def confirm() -> bool:
        if yes or not hw.confirm_before_enable:
            return True
        if not sys.stdin.isatty():
            raise ConfigError(
                "--yes",
                "the drives ask for confirmation: no terminal to ask on, pass --yes to enable them",
            )
        return ask(f"Enable the drives of {hw.name} and run?")

    return confirm


def ask(question: str) -> bool:
    """A yes/no question on the terminal (default no), read in short waits: the process's
    other threads (Arrow's, numba's) may take a SIGINT meant for it, and a read blocked in the
    main thread would then never see it; between waits the handler runs, so Ctrl-C at the
    question ends the command at once."""
    while True:
        click.echo(f"{question} [y/N]: ", err=True, nl=False)
        line = b""
        while not line.endswith(b"\n"):
            if select.select([sys.stdin], [], [], 0.1)[0]:
                chunk = os.read(sys.stdin.fileno(), 1024)
                if not chunk:  # the terminal closed: no answer is a no
                    return False
                line += chunk
        answer = line.decode(errors="replace").strip().lower()
        if answer in ("y", "yes"):
            return True
        if answer in ("", "n", "no"):
            return False
        click.echo("Error: answer y or n", err=True)


def print_outcome(outcome, as_json: bool, step_locked: bool) -> None:
    """The run's JSON object (`--json`), or its buses, run directory, energy and timing."""
    if as_json:
        record = {"run_dir": str(outcome.run.path) if outcome.run else None}
        record |= {"status": outcome.status, "commissioning": outcome.report}
        click.echo(json.dumps(record | outcome.summary))
        return
    for b in outcome.report.get("buses", []):
        click.echo(f"bus {b['bus']}: {b['drives']} drives, load {100 * b['load']:.1f} %")
    if outcome.run is None:
        click.echo("dry run: every drive found, checked and configured; nothing enabled")
        return
    t = outcome.summary.get("timing", {})
    click.echo(f"run       {outcome.run.path}  ({outcome.status})")
    energy = outcome.summary.get("energy_consumed_J")
    click.echo(f"energy    {'n/a' if energy is None else f'{energy:.1f}'} J consumed")
    period = t.get("period_s", {})  # none in a run of one tick
    work = t.get("host_work_s", {}).get("p99", math.nan)
    if t and step_locked:  # not paced: its deadlines mean nothing
        click.echo(
            f"timing    step-locked, not paced: {t['ticks']} ticks, "
            f"period p50 {1e3 * period.get('p50', math.nan):.3f} ms"
        )
    elif t:
        click.echo(
            f"timing    {t['missed_deadlines']} missed deadlines of {t['ticks']} ticks; "
            f"period p99 {1e3 * period.get('p99', math.nan):.3f} ms; "
            f"host work p99 {1e6 * work:.0f} µs"
        )


def start_offset_rad(degrees: tuple[float, ...]) -> tuple[float, ...]:
    """--start-offset-deg in radians; ConfigError unless three finite angles within ±90°."""
    if not all(math.isfinite(x) and abs(x) <= 90 for x in degrees):
        raise ConfigError("--start-offset-deg", "three finite angles within ±90°")
    return tuple(math.radians(x) for x in degrees)


def parse_fault(text: str, faults) -> None:
    """`kind:target@tick`, `spike:role@tick=offset`, `drop-every:n`, `late:seconds`,
    `reject-mapping:role`, `stuck-fault:role`, `refuse-enable:role`,
    `identity:role=product code`, `corrupt-every:n`, `truncate-every:n` (a serial bridge's
    STATE frames; its identity and setup are `identity:bridge=…`, `reject-mapping:bridge`)."""
    kind, _, rest = text.partition(":")
    if kind not in FAULT_KINDS or not rest:
        raise ConfigError(
            "--fault",
            f"expected one of {', '.join(FAULT_KINDS)} as kind:target[@tick][=value], got {text!r}",
        )
    target = rest.partition("@")[0].partition("=")[0]
    bus_wide = ("drop-every", "late", "bus-silent", "bus-off", "error-warning", *FAULT_KINDS[-2:])
    from eleg_cli.config.hardware import IMU, ROLES

    nodes = (*ROLES, IMU, BRIDGE) if kind in ("identity", "reject-mapping") else (*ROLES, IMU)
    if kind not in bus_wide and target not in nodes:
        raise ConfigError(
            "--fault", f"{target!r} is not a node; expected one of {', '.join(nodes)}"
        )
    try:
        if kind == "drop-every":
            faults.drop_every = _fault_number(rest, text, 1, MAX_FAULT_TICK, integer=True)
        elif kind == "corrupt-every":
            faults.corrupt_every = _fault_number(rest, text, 1, MAX_FAULT_TICK, integer=True)
        elif kind == "truncate-every":
            faults.truncate_every = _fault_number(rest, text, 1, MAX_FAULT_TICK, integer=True)
        elif kind == "late":
            faults.late_s = _fault_number(rest, text, 1e-6, MAX_LATE_S)
        elif kind == "reject-mapping":
            faults.reject_mapping.add(rest)
        elif kind == "stuck-fault":
            faults.stuck_in_fault.add(rest)
        elif kind == "refuse-enable":
            faults.refuse_enable.add(rest)
        elif kind == "identity":
            role, _, code = rest.partition("=")
            faults.identity[role] = _fault_number(code, text, 0, 2**32 - 1, integer=True)
        else:
            target, _, tick = rest.partition("@")
            tick, _, value = tick.partition("=")
            field = {
                "silent": faults.silent,
                "emcy": faults.emcy,
                "bus-silent": faults.bus_silent,
                "bus-off": faults.bus_off,
                "error-warning": faults.error_warning,
                "no-heartbeat": faults.no_heartbeat,
                "drive-fault": faults.drive_fault,
                "spike": faults.spike,
            }[kind]
            at = _fault_number(tick, text, 0, MAX_FAULT_TICK, integer=True)
            field[target] = (at, _fault_number(value, text, -10, 10)) if kind == "spike" else at
    except ValueError:
        raise ConfigError("--fault", f"cannot read the number in {text!r}") from None


MAX_FAULT_TICK = 10**9  # ticks or a period in frames: 11 days at 1 kHz
MAX_LATE_S = 1.0  # a TPDO later than a second is a silent drive: `silent:` says that


def _fault_number(text: str, spec: str, low: float, high: float, integer: bool = False):
    """A fault's tick, period or value in [low, high] (ValueError if it is not a number)."""
    value = int(text, 0) if integer else float(text)
    if not low <= value <= high:  # NaN fails too
        raise ConfigError("--fault", f"{spec!r}: expected a number from {low:g} to {high:g}")
    return value


@click.command("emulate")
@config_options("leg.trunk.mass_kg=15")
@hardware_option
@profile_option
@click.option(
    "--step-locked",
    is_flag=True,
    help="Advance the plant one period per SYNC (or CYCLE) whatever the wall clock says "
    "(deterministic), and arm no watchdog.",
)
@click.option(
    "--fault",
    "fault_specs",
    multiple=True,
    metavar="KIND:TARGET[@TICK][=VALUE]",
    help="Inject a fault (repeatable): silent:knee_pb@2000, emcy:ankle_esb@500, "
    "drive-fault:hip_pb@100, spike:knee_pb@300=0.5, bus-silent:a@1000, drop-every:10, "
    "late:0.002, reject-mapping:knee_pb, stuck-fault:hip_pb, refuse-enable:knee_pb, "
    "identity:knee_pb=0x12, "
    "no-heartbeat:knee_pb@1000; a serial bridge also corrupt-every:50, truncate-every:50.",
)
@click.option(
    "--start-offset-deg",
    type=(float, float, float),
    default=(0.0, 0.0, 0.0),
    metavar="ANKLE KNEE HIP",
    help="Start the leg this far from the profile's first pose (run-hardware ramps it there).",
)
def emulate_command(
    config_name,
    config_dirs,
    overrides,
    hardware_name,
    profile,
    step_locked,
    fault_specs,
    start_offset_deg,
):
    """An emulated eLeg on the buses of a hardware config: one CANopen node per drive (the
    shipped EDS), CiA 402, TPDOs on SYNC; or, for a `[serial]` config, the serial bridge on a
    pseudo-terminal linked at `serial.port`. The simulation is its plant, at rest at the
    profile's first pose (or `--start-offset-deg` from it). Serves until Ctrl-C or SIGTERM.

    \b
    Examples:
      eleg emulate --config mono --hardware eleg-udp &
      eleg emulate --config bi --hardware eleg-udp --fault emcy:knee_esb@5000
    """
    from eleg_cli.hardware.emulated_drive import Faults
    from eleg_cli.pipelines.emulate import build_emulator

    with signal_stop() as stop:
        try:
            from eleg_cli.config.loader import (
                load_config,
                load_hardware,
                load_profile,
                resolve_profile_path,
            )

            config, config_path = load_config(config_name, overrides, None, config_dirs)
            hw, hw_path = load_hardware(hardware_name, config_dirs)
            profile_def = load_profile(
                resolve_profile_path(config, config_path, profile, config_dirs)
            )
            faults = Faults()
            for spec in fault_specs:
                parse_fault(spec, faults)
            offset = start_offset_rad(start_offset_deg)
            emulator = build_emulator(
                config, profile_def, hw, hw_path, step_locked, faults, None, offset
            )
        except ElegError as e:
            raise CliError(e) from None
        stop.arm()
        where = (
            f"a serial bridge at {hw.serial.port}"
            if hw.serial is not None
            else f"{len(hw.nodes)} drives on {len(hw.buses)} buses"
        )
        pace = "step-locked" if step_locked else "real-time"
        click.echo(
            f"emulating {hw.name} ({config.name}): {where}, {pace}; Ctrl-C to stop", err=True
        )
        # served on this thread, which the signals reach (the handler sets `stop`, which the
        # serving loop asks between frames): no second thread beside it on the emulator's CPU
        failure = None
        try:
            emulator.run(stop)
        except Exception as e:  # noqa: BLE001 - the command says so and exits 1
            failure = e
    click.echo(f"emulator stopped after {emulator.ticks} ticks", err=True)
    if failure is not None:
        detail = (
            str(failure)
            if isinstance(failure, ElegError)
            else f"{type(failure).__name__}: {failure}"
        )
        raise click.ClickException(f"the emulator failed: {one_line(detail)}")
