"""The leg's channels as every transport reports them: the five drives and the foot's IMU, each
a row of integer counts in one fixed order, whatever frames carried them (CAN PDOs, the serial
bridge's STATE). Decoding a transport ends here; counts → SI happens once, in host_tick.py."""

from eleg_cli.config.hardware import IMU
from eleg_cli.names import ESB_SLOTS, JOINTS

CHANNELS = (*(f"{j}_pb" for j in JOINTS), *(f"{e}_esb" for e in ESB_SLOTS), IMU)
N_CHANNELS = len(CHANNELS)
DRIVES = N_CHANNELS - 1  # the IMU only reports
FIRST_ESB, IMU_CHANNEL = len(JOINTS), N_CHANNELS - 1
VALUES = 5  # counts per channel row (the widest: a PB drive)

# a row's counts: PB joint, motor, joint rate, motor rate, current; ESB slider, tendon force,
# slider rate, current; IMU foot pitch
PB_FIELDS, ESB_FIELDS, IMU_FIELDS = 5, 4, 1
WIDTHS = (*(PB_FIELDS,) * len(JOINTS), *(ESB_FIELDS,) * len(ESB_SLOTS), IMU_FIELDS)

# SI units per count, in this order (host_tick.si_per_count)
JOINT, MOTOR, RATE, SLIDER, FORCE, SLIDER_RATE, CURRENT, PITCH = range(8)


def channel_name(channel: int) -> str:
    """A channel's role, or "the bridge" for a number that is none (an EMCY of the link)."""
    return CHANNELS[channel] if 0 <= channel < N_CHANNELS else "the bridge"
