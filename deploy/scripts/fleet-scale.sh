#!/usr/bin/env bash
# The fleet bridge's scale figures on one host: for N = 1, 2, 4 stacks, one batch of N
# runs without bridges and one with a `wmr bridge` per stack and one `wmr fleet watch`
# of them all; per stack its controller compute p99 and deadline misses (summary.json),
# per bridge its CPU (and the watch's), and the end-to-end delay of a status update (watch) and of a
# goal's answer (`wmr fleet goal` against `wmr goal` on the robot, each a whole command:
# process start, joining, planning, the controller's switch).
#
#   deploy/scripts/fleet-scale.sh [OUT_DIR]
#
# env: BIN (the binaries, default target/release; a wmr built with --features fleet),
# DURATION (s of each run, default 40), COUNTS (default "1 2 4").
# Writes OUT_DIR/scale.md (default fleet-scale/) and prints it. Loopback only.
set -euo pipefail
BIN=${BIN:-target/release}
D=${DURATION:-40}
COUNTS=${COUNTS:-"1 2 4"}
OUT=${1:-fleet-scale}
W="$BIN/wmr"
[ -x "$W" ] || { echo "$0: $W: not found (build with --features fleet, or set BIN)" >&2; exit 2; }
mkdir -p "$OUT"
port0=$((20000 + ($$ % 500) * 8))
tick=$(getconf CLK_TCK)
results="$OUT/results.tsv"
: >"$results"

cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat" 2>/dev/null || echo 0; }

batch() { # N BRIDGED(0|1)
    local n=$1 bridged=$2 tag="n$1-$([ "$2" = 1 ] && echo bridge || echo plain)"
    local launchers=() bridges=() ids=() connects=() k
    for k in $(seq 1 "$n"); do
        local id="fs$$-$tag-$k"
        ids+=("$id")
        "$W" run --quiet --record off --stack "$id" --duration "$D" --out "$OUT/$tag/$k" \
            >"$OUT/$tag-$k.log" 2>&1 &
        launchers+=($!)
    done
    sleep 8
    if [ "$bridged" = 1 ]; then
        for k in $(seq 1 "$n"); do
            local ep="tcp/127.0.0.1:$((port0 + k))"
            connects+=(--connect "$ep")
            for _ in $(seq 1 30); do
                "$W" bridge --stack "${ids[$((k - 1))]}" --robot "robot-$k" --commands \
                    --listen "$ep" 2>>"$OUT/$tag-bridge-$k.log" &
                local b=$!
                sleep 1
                if kill -0 "$b" 2>/dev/null; then bridges+=($b); break; fi
            done
        done
        local bstart=$(date +%s.%N)
        /usr/bin/time -f "%U %S %e" -o "$OUT/$tag-watch.time" \
            "$W" fleet "${connects[@]}" watch --duration $((D - 20)) >"$OUT/$tag-watch.log" 2>&1 &
        local watch=$!
        sleep 3
    fi
    # One goal per robot, mid-run: remote through its bridge, or local.
    for k in $(seq 1 "$n"); do
        local t0 t1
        t0=$(date +%s.%N)
        if [ "$bridged" = 1 ]; then
            "$W" fleet --connect "tcp/127.0.0.1:$((port0 + k))" --timeout 30 goal "robot-$k" \
                --station press >>"$OUT/$tag-goal.log" 2>&1 || true
        else
            "$W" goal --stack "${ids[$((k - 1))]}" --timeout 30 --station press \
                >>"$OUT/$tag-goal.log" 2>&1 || true
        fi
        t1=$(date +%s.%N)
        printf 'goal\t%s\t%s\t%.3f\n' "$tag" "$k" "$(echo "$t1 - $t0" | bc)" >>"$results"
    done
    if [ "$bridged" = 1 ]; then
        wait "$watch" || true
        local now=$(date +%s.%N)
        for k in $(seq 1 "$n"); do
            local ticks
            ticks=$(cpu_ticks "${bridges[$((k - 1))]}")
            printf 'bridge_cpu\t%s\t%s\t%.2f\n' "$tag" "$k" \
                "$(echo "100 * $ticks / $tick / ($now - $bstart)" | bc -l)" >>"$results"
        done
    fi
    for p in "${launchers[@]}"; do wait "$p" || true; done
    for p in "${bridges[@]}"; do wait "$p" || true; done
    for k in $(seq 1 "$n"); do
        python3 - "$OUT/$tag/$k/summary.json" "$tag" "$k" >>"$results" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
c = s["latency_ns"]["compute"]
print(f"stack\t{sys.argv[2]}\t{sys.argv[3]}\t{c['p99'] / 1e3:.0f}\t{s['deadline_misses']}\t{s['cycles']}")
PY
    done
    if [ "$bridged" = 1 ]; then
        grep -E '^  robot-' "$OUT/$tag-watch.log" | sed "s/^/delay\t$tag\t/" >>"$results" || true
        awk -v t="$tag" '{ printf "watch_cpu\t%s\t1\t%.2f\n", t, 100 * ($1 + $2) / $3 }' \
            "$OUT/$tag-watch.time" >>"$results" || true
    fi
}

for n in $COUNTS; do
    batch "$n" 0
    batch "$n" 1
done

python3 - "$results" "$D" "$BIN" >"$OUT/scale.md" <<'PY'
import sys, collections, re
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1]) if l.strip()]
print(f"Fleet scale figures: {sys.argv[2]} s runs, binaries {sys.argv[3]}, this host.\n")
print("| N | bridges | controller compute p99 (µs), per stack | deadline misses, per stack | bridge CPU (%), per bridge | watch CPU (%) | status delay p50 / p99 (ms) | goal answer (s), per robot |")
print("|---|---|---|---|---|---|---|---|")
by = collections.defaultdict(lambda: collections.defaultdict(list))
for r in rows:
    by[r[1]][r[0]].append(r[2:])
for tag in sorted(by, key=lambda t: (int(t.split("-")[0][1:]), t)):
    n, kind = tag.split("-")
    d = by[tag]
    comp = ", ".join(x[1] for x in d["stack"])
    miss = ", ".join(f"{x[2]} of {x[3]}" for x in d["stack"])
    cpu = ", ".join(x[1] for x in d["bridge_cpu"]) or "–"
    delays = []
    for x in d["delay"]:
        m = re.search(r"p50 ([\d.]+) ms, p99 ([\d.]+) ms", x[0])
        if m:
            delays.append(f"{m.group(1)} / {m.group(2)}")
    goal = ", ".join(x[1] for x in d["goal"])
    wcpu = ", ".join(x[1] for x in d["watch_cpu"]) or "–"
    print(f"| {n[1:]} | {'yes' if kind == 'bridge' else 'no'} | {comp} | {miss} | {cpu} | {wcpu} | {'; '.join(delays) or '–'} | {goal} |")
PY
cat "$OUT/scale.md"
