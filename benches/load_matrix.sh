#!/usr/bin/env bash
# The server's load figures, one run after the other on one machine: `load` at 1,000 vehicles
# (10-sample frames), 5,000 (10-sample frames) and 10,000 (20-sample frames), 100 Hz, binary,
# each against a fresh server on a fresh SQLite database, with the load generator beside it.
# Prints one JSON line per run: the load report, plus the server's peak RSS while streaming,
# its RSS idle, and the difference per streaming vehicle.
#
#   [ACK_EVERY=N] [LOAD=LOAD_BINARY] benches/load_matrix.sh BINARY [DURATION_S] [VEHICLES:BATCH ...]
#   benches/load_matrix.sh target/release/ugv-fdi 20 1000:10 5000:10 10000:20
# ACK_EVERY asks the server for an ack every N frames (default 1); LOAD runs the load
# generator of another build against BINARY's server (default: BINARY's own).
set -euo pipefail

bin=$(realpath "$1")
load=$(realpath "${LOAD:-$1}")
ack_every=${ACK_EVERY:-1}
duration=${2:-20}
shift $(( $# >= 2 ? 2 : 1 ))
runs=("$@")
[[ ${#runs[@]} -gt 0 ]] || runs=(1000:10 5000:10 10000:20)
port=${LOAD_PORT:-18090}

rss_kib() { awk '/^VmRSS/ {print $2}' "/proc/$1/status"; }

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
  report=$("$load" load --server "http://127.0.0.1:$port" --vehicles "$vehicles" --rate 100 \
    --batch "$batch" --ack-every "$ack_every" --binary --duration "$duration" | tail -n 1)
  peak=$(cat "$dir/peak")
  kill "$server" 2>/dev/null || true
  wait "$server" 2>/dev/null || true
  kill "$sampler" 2>/dev/null || true
  python3 -c '
import json, sys
r = json.loads(sys.argv[1])
idle, peak, n = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
r["sustained_percent"] = round(100 * r["processed_samples_per_s"] / r["target_samples_per_s"], 2)
r["server_rss_idle_kib"] = idle
r["server_rss_peak_kib"] = peak
r["server_kib_per_vehicle"] = round((peak - idle) / n, 2)
print(json.dumps(r))
' "$report" "$idle" "$peak" "$vehicles"
  rm -rf "$dir"
done
