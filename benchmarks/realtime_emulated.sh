#!/bin/bash
# Issue 8's acceptance run: `eleg emulate` and `eleg run-hardware` as two processes over
# udp_multicast, real time at 1 kHz, inside a loopback-only network namespace (needs root).
# usage: sudo benchmarks/realtime_emulated.sh [DURATION_S] [HARDWARE] [OUT]
# prints the run's timing statistics and its consumed energy next to `eleg simulate`'s.
set -u
D=${1:-140}; HW=${2:-eleg-udp}; OUT=${3:-runs/realtime}
ELEG=${ELEG:-$(dirname "$0")/../.venv/bin/eleg}
TMP=$(mktemp -d)
unshare -n bash -c "
  ip link set lo up && ip route add 224.0.0.0/4 dev lo
  $ELEG emulate --config mono --hardware $HW 2> $TMP/emu.err &
  EMU=\$!
  for i in \$(seq 1 1200); do grep -q emulating $TMP/emu.err && break; sleep 0.1; done
  $ELEG run-hardware --config mono --hardware $HW --yes --duration $D --out $OUT --json \
      > $TMP/host.json 2> $TMP/host.err
  echo \$? > $TMP/host.code
  kill -INT \$EMU; wait \$EMU
"
$ELEG simulate --config mono --duration "$D" --out "$OUT" --json > "$TMP/sim.json" 2>/dev/null
python3 - "$TMP" <<'PY'
import json, sys
tmp = sys.argv[1]
hw, sim = json.load(open(f"{tmp}/host.json")), json.load(open(f"{tmp}/sim.json"))
code = open(f"{tmp}/host.code").read().strip()
print(f"run-hardware exit {code}: {hw['status']} {hw.get('failure_reason') or ''}")
t = hw.get("timing", {})
print(f"ticks {t.get('ticks')}, missed deadlines {t.get('missed_deadlines')} "
      f"({100 * t.get('missed_deadlines_fraction', 0):.2f} %)")
for k in ("period_s", "lateness_s", "round_trip_s"):
    v = t.get(k, {})
    print(f"{k:14s} p50 {v.get('p50', 0) * 1e6:7.0f} µs  p99 {v.get('p99', 0) * 1e6:7.0f} µs  "
          f"max {v.get('max', 0) * 1e6:7.0f} µs")
e_hw, e_sim = hw.get("energy_consumed_J"), sim.get("energy_consumed_J")
if e_hw and e_sim:
    print(f"consumed energy: emulated {e_hw:.1f} J, simulated {e_sim:.1f} J "
          f"({100 * (e_hw / e_sim - 1):+.2f} %)")
print(f"runs: {hw.get('run_dir')}  {sim.get('run_dir')}")
PY
