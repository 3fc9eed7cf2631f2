#!/usr/bin/env bash
# `wmr check-rt` against cyclictest (Debian package rt-tests) on this machine, with the
# same settings: one thread, absolute-deadline sleeps every 1000 us on CLOCK_MONOTONIC,
# /dev/cpu_dma_latency held at 0 (both tools' default). Runs are interleaved (check-rt,
# cyclictest, check-rt, ...) so a change in the machine's load hits both alike; each
# run prints min/p50/p99/p99.9/max in us, cyclictest's percentiles from its 1 us
# histogram.
#
#   deploy/scripts/check-rt-vs-cyclictest.sh [RUNS] [SECONDS] [PRIORITY]
#
# PRIORITY 0 (the default) measures under SCHED_OTHER, as the stack's default config
# runs; 1-99 under SCHED_FIFO at that priority (both tools' -p / --rt-priority).
set -euo pipefail
runs=${1:-3}
secs=${2:-10}
prio=${3:-0}
wmr=${WMR:-$(dirname "$0")/../../target/release/wmr}
command -v cyclictest >/dev/null || { echo "cyclictest not found: apt-get install rt-tests" >&2; exit 2; }
[ -x "$wmr" ] || { echo "$wmr not found: cargo build --release --workspace, or set WMR=path/to/wmr" >&2; exit 2; }
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
loops=$((secs * 1000))
rt=()
policy=(--policy=other)
if [ "$prio" -gt 0 ]; then rt=(--rt-priority "$prio"); policy=(--policy=fifo -p "$prio"); fi

printf '%-11s %3s %9s %8s %8s %8s %8s %8s\n' tool run count min p50 p99 p99.9 max
for i in $(seq 1 "$runs"); do
  "$wmr" check-rt --duration "$secs" --period-us 1000 "${rt[@]}" --json --out "$out/wmr" >"$out/wmr.json" || true
  python3 - "$out/wmr.json" "$i" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))["wakeup_latency_ns"]
us = lambda k: r[k] / 1e3
print(f"{'check-rt':<11} {sys.argv[2]:>3} {r['count']:>9} {us('min'):8.1f} {us('p50'):8.1f} {us('p99'):8.1f} {us('p999'):8.1f} {us('max'):8.1f}")
PY
  # -m mlockall as cyclictest recommends; -h: a histogram of 1 us buckets up to 100 ms.
  # Under SCHED_OTHER cyclictest's thread keeps the default 50 us timer slack (check-rt
  # and the stack set 1 ns), which delays its median wake-up by about that; under
  # SCHED_FIFO the kernel applies no slack, so that is the like-for-like comparison.
  cyclictest -q -m -t1 "${policy[@]}" -i 1000 -l "$loops" -h 100000 >"$out/cyc.txt"
  python3 - "$out/cyc.txt" "$i" <<'PY'
import sys
buckets, lo, hi, over = {}, None, None, 0
for line in open(sys.argv[1]):
    if line.startswith("# Min Latencies:"):
        lo = int(line.split()[3])
    elif line.startswith("# Max Latencies:"):
        hi = int(line.split()[3])
    elif line.startswith("# Histogram Overflows:"):
        over = int(line.split()[3])
    elif not line.startswith("#") and line.strip():
        us, n = line.split()[:2]
        if int(n):
            buckets[int(us)] = int(n)
total = sum(buckets.values()) + over
def pct(q):
    seen = 0
    for us in sorted(buckets):
        seen += buckets[us]
        if seen >= q * total:
            return float(us)
    return float(hi)
print(f"{'cyclictest':<11} {sys.argv[2]:>3} {total:>9} {lo:8.1f} {pct(.5):8.1f} {pct(.99):8.1f} {pct(.999):8.1f} {hi:8.1f}")
PY
done
