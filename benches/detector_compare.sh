#!/usr/bin/env bash
# The detector's cost against an earlier commit, measured as issue 15 asks: `cargo bench
# --bench detector` built at BASE (a worktree) and at the working tree, then run one after the
# other, ROUNDS times: BASE with `--save-baseline before`, the working tree with
# `--baseline-lenient before`. Prints each round's medians and their ratio, then the instructions a sample of both
# (`examples/push_profile` under callgrind, fixed and jittered), which do not depend on what
# else the machine runs. Both builds are the math alone (`--no-default-features`).
#
#   benches/detector_compare.sh BASE [ROUNDS]
#   benches/detector_compare.sh acb73fc 3
set -euo pipefail

base_rev=$1
rounds=${2:-3}
# shellcheck source=benches/support/base_worktree.sh
source "$(dirname "$0")/support/base_worktree.sh"

# Builds the benchmark and the profiling example in DIR with the target directory TARGET, and
# copies them to $work/NAME.bench and NAME.profile. Each tree has its own target directory:
# in a shared one, cargo's copy of an example at release/examples/NAME is the last tree's to
# build it, and a tree whose build is fresh would be measured with the other tree's binary.
build() {
  local dir=$1 name=$2 target=$3
  (
    cd "$dir"
    CARGO_TARGET_DIR="$target" cargo bench --bench detector --no-default-features \
      --no-run --message-format=json 2>/dev/null |
      python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "detector":
        print(m["executable"])' >"$work/$name.path"
    CARGO_TARGET_DIR="$target" cargo build --release --example push_profile \
      --no-default-features 2>/dev/null
  )
  cp "$(cat "$work/$name.path")" "$work/$name.bench"
  cp "$target/release/examples/push_profile" "$work/$name.profile"
}
build "$work/base" base "$work/target"
build "$root" head "$root/target"

export CRITERION_HOME="$work/criterion"
for round in $(seq "$rounds"); do
  # Lenient: a benchmark BASE does not have yet is reported alone.
  "$work/base.bench" --bench --save-baseline before >"$work/base.log" 2>&1 ||
    { cat "$work/base.log"; exit 1; }
  "$work/head.bench" --bench --baseline-lenient before >"$work/head.log" 2>&1 ||
    { cat "$work/head.log"; exit 1; }
  python3 - "$CRITERION_HOME" "$round" "$base_rev" <<'EOF'
import json, pathlib, sys
home, round_, base = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3]
def median(path):
    return json.loads(path.read_text())["median"]["point_estimate"]
print(f"round {round_}: benchmark, {base} ns, now ns, now / {base}")
for bench in sorted(p.parent.parent for p in home.glob("detector/*/new/estimates.json")):
    now = median(bench / "new/estimates.json")
    if (bench / "before/estimates.json").exists():
        before = median(bench / "before/estimates.json")
        print(f"  {bench.name:32} {before:8.1f} {now:8.1f} {now / before:6.3f}")
    else:
        print(f"  {bench.name:32} {'-':>8} {now:8.1f}")
EOF
done

if command -v valgrind >/dev/null; then
  echo "instructions a sample (push_profile, its figure-eight twice): $base_rev, now"
  for jitter in 0 0.2; do
    row="  jitter $jitter:"
    for name in base head; do
      # One run: the profile's own line ("N samples, ...") and callgrind's total.
      row+=" $(valgrind --tool=callgrind --callgrind-out-file="$work/cg" \
        --toggle-collect='*Detector*push*' "$work/$name.profile" "$jitter" 2 fixed 2>&1 |
        awk '/ samples, / {n = $1} /refs:/ {gsub(",", "", $NF); i = $NF}
             END {printf "%d", i / (2 * n)}')"
    done
    echo "$row"
  done
fi
