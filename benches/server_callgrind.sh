#!/usr/bin/env bash
# The whole server's instructions a frame, sockets and tasks included: the server runs under
# callgrind twice, with `load` streaming for SHORT and then LONG seconds (10-sample binary
# frames, 100 Hz), and the difference of the two totals is divided by the extra frames, so
# that start-up and registration cancel out. Instruction counts do not depend on what else the
# machine runs; the timing-dependent part (how often tasks poll) is small at this load.
#
#   [LOAD=LOAD_BINARY] benches/server_callgrind.sh BINARY [VEHICLES] [ACK_EVERY] [SHORT] [LONG]
#   benches/server_callgrind.sh target/release/ugv-fdi 50 10 10 20
set -euo pipefail

bin=$(realpath "$1")
load=$(realpath "${LOAD:-$1}")
vehicles=${2:-50}
ack_every=${3:-10}
short=${4:-10}
long=${5:-20}
port=${LOAD_PORT:-18111}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT

total() {
  valgrind --tool=callgrind --callgrind-out-file="$dir/cg.$1" "$bin" serve \
    --bind "127.0.0.1:$port" --db "$dir/fleet-$1.db" --stale-after 60 >"$dir/server-$1.log" 2>&1 &
  local vg=$!
  for _ in $(seq 300); do
    curl -sf "http://127.0.0.1:$port/healthz" >/dev/null && break
    sleep 0.2
  done
  "$load" load --server "http://127.0.0.1:$port" --vehicles "$vehicles" --rate 100 --batch 10 \
    --ack-every "$ack_every" --binary --duration "$1" >"$dir/load-$1.json"
  kill -INT "$vg"
  wait "$vg" || true
  awk '/^summary:/ {print $2}' "$dir/cg.$1"
}

a=$(total "$short")
b=$(total "$long")
python3 -c '
import sys
a, b, v, s, l, ack = map(float, sys.argv[1:])
frames = v * 10 * (l - s)
print(f"{(b - a) / frames:.0f} instructions a frame ({(b - a) / frames / 10:.0f} a sample), "
      f"{v:.0f} vehicles, ack every {ack:.0f}")
' "$a" "$b" "$vehicles" "$short" "$long" "$ack_every"
