#!/usr/bin/env bash
# Whether the working tree raises and clears the same alarms at the same times as an earlier
# commit, on every scenario's log: what issue 15 asks of a faster detector. Builds
# `ugv-fdi` at BASE (in a worktree, its own target directory) and at the working tree,
# writes every scenario's sample logs (`scenario NAME --log`; the Monte Carlo sweep with one
# replicate) and the first logs again at 20 Hz and 10 Hz (every 5th and 10th sample, for
# the low-rate path), runs `detect` on each with the log's friction, `--friction 1.2` and
# `--friction auto`, and compares each alarm's event, kind, actuator and time. The residuals
# and thresholds in the alarms may differ in their last bits; the alarms may not.
#
#   [BASE_BINARY=PATH] benches/alarms_compare.sh BASE    (BASE_BINARY: BASE's ugv-fdi, built already)
#   benches/alarms_compare.sh e738583
set -euo pipefail

base_rev=$1
# shellcheck source=benches/support/base_worktree.sh
source "$(dirname "$0")/support/base_worktree.sh"

old=${BASE_BINARY:-$work/target/release/ugv-fdi}
if [ -z "${BASE_BINARY:-}" ]; then
  (cd "$work/base" && CARGO_TARGET_DIR="$work/target" cargo build --release --bin ugv-fdi 2>/dev/null)
fi
(cd "$root" && cargo build --release --bin ugv-fdi 2>/dev/null)
new="$root/target/release/ugv-fdi"

logs="$work/logs"
mkdir -p "$logs/low-rate"
for name in $("$new" scenario --list | awk '{print $1}'); do
  if [ "$name" = mismatch-sweep ]; then
    "$new" scenario "$name" --out "$logs/$name" --log --replicates 1 --jobs 1 >/dev/null
  else
    "$new" scenario "$name" --out "$logs/$name" --log >/dev/null
  fi
done
for f in $(find "$logs/circle-fault" "$logs/swarm" "$logs/friction-mismatch" -path '*/log/*' -name '*.csv' | sort | head -8); do
  for k in 5 10; do
    awk -v k="$k" 'NR == 1 || (NR - 2) % k == 0' "$f" >"$logs/low-rate/$(basename "$(dirname "$(dirname "$f")")")-$(basename "$f" .csv)-every$k.csv"
  done
done

alarms() {
  # detect's summary goes to standard error; a failing run stops the script (pipefail).
  "$1" detect --input "$2" ${3:+--friction "$3"} 2>/dev/null | python3 -c '
import json, sys
for line in sys.stdin:
    e = json.loads(line)
    print(e["event"], e["kind"], e.get("actuator"), repr(e["t"]))'
}

runs=0
events=0
differ=0
for f in $(find "$logs" -path '*/log/*' -name '*.csv' | sort) $(find "$logs/low-rate" -name '*.csv' | sort); do
  for friction in "" 1.2 auto; do
    a=$(alarms "$old" "$f" "$friction")
    b=$(alarms "$new" "$f" "$friction")
    runs=$((runs + 1))
    events=$((events + $(printf '%s' "$a" | grep -c . || true)))
    if [ "$a" != "$b" ]; then
      differ=$((differ + 1))
      echo "differ: ${f#"$logs"/} ${friction:-default}"
      diff <(echo "$a") <(echo "$b") | head -6 || true
    fi
  done
done
echo "$runs runs of detect, $events alarm events at $base_rev; $differ runs differ"
[ "$differ" -eq 0 ]
