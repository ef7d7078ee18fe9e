#!/usr/bin/env bash
# The server's load figures, one run after the other on one machine: `load` at 1,000 vehicles
# (10-sample frames), 5,000 (10-sample frames) and 10,000 (20-sample frames), 100 Hz, binary,
# each against a fresh server on a fresh SQLite database, with the load generator beside it.
# Prints one JSON line per run: the load report, plus the server's peak RSS while streaming,
# its RSS idle, the difference per streaming vehicle, and the server's CPU time per sample
# (steadier than the sustained rate when the load generator shares the cores).
#
#   [ACK_EVERY=N] [RATE=HZ] [LOAD=LOAD_BINARY] benches/load_matrix.sh BINARY [DURATION_S] [VEHICLES:BATCH ...]
#   benches/load_matrix.sh target/release/ugv-fdi 20 1000:10 5000:10 10000:20
# ACK_EVERY asks the server for an ack every N frames (default 1); RATE is each vehicle's
# sample rate (default 100 Hz: below it, a vehicle's memory shows without a backlog); LOAD runs the load
# generator of another build against BINARY's server (default: BINARY's own).
set -euo pipefail

bin=$(realpath "$1")
load=$(realpath "${LOAD:-$1}")
ack_every=${ACK_EVERY:-1}
rate=${RATE:-100}
duration=${2:-20}
shift $(( $# >= 2 ? 2 : 1 ))
runs=("$@")
[[ ${#runs[@]} -gt 0 ]] || runs=(1000:10 5000:10 10000:20)
port=${LOAD_PORT:-18090}

rss_kib() { awk '/^VmRSS/ {print $2}' "/proc/$1/status"; }
# The process's user and system CPU time so far, in clock ticks.
cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }

for run in "${runs[@]}"; do
  vehicles=${run%:*}
  batch=${run#*:}
  dir=$(mktemp -d)
  "$bin" serve --bind "127.0.0.1:$port" --db "$dir/fleet.db" --stale-after 60 \
    >"$dir/server.log" 2>&1 &
  server=$!
  for _ in $(seq 100); do
    curl -sf "http://127.0.0.1:$port/healthz" >/dev/null && break
    sleep 0.1
  done
  idle=$(rss_kib "$server")
  cpu_before=$(cpu_ticks "$server")
  # Peak RSS while the vehicles stream, sampled every half second.
  (
    peak=0
    while kill -0 "$server" 2>/dev/null; do
      r=$(rss_kib "$server" 2>/dev/null || echo 0)
      (( r > peak )) && peak=$r && echo "$peak" >"$dir/peak"
      sleep 0.5
    done
  ) &
  sampler=$!
  report=$("$load" load --server "http://127.0.0.1:$port" --vehicles "$vehicles" --rate "$rate" \
    --batch "$batch" --ack-every "$ack_every" --binary --duration "$duration" | tail -n 1)
  peak=$(cat "$dir/peak")
  cpu=$(( $(cpu_ticks "$server") - cpu_before ))
  kill "$server" 2>/dev/null || true
  wait "$server" 2>/dev/null || true
  kill "$sampler" 2>/dev/null || true
  python3 -c '
import json, sys
r = json.loads(sys.argv[1])
idle, peak, n = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
cpu_s = int(sys.argv[5]) / int(sys.argv[6])
r["sustained_percent"] = round(100 * r["processed_samples_per_s"] / r["target_samples_per_s"], 2)
r["server_rss_idle_kib"] = idle
r["server_rss_peak_kib"] = peak
r["server_kib_per_vehicle"] = round((peak - idle) / n, 2)
# Server CPU (user and system) over the run, registrations included.
r["server_cpu_s"] = round(cpu_s, 2)
r["server_cpu_us_per_sample"] = round(1e6 * cpu_s / max(r["samples_processed"], 1), 3)
print(json.dumps(r))
' "$report" "$idle" "$peak" "$vehicles" "$cpu" "$(getconf CLK_TCK)"
  rm -rf "$dir"
done
