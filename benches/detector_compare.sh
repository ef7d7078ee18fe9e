#!/usr/bin/env bash
# The detector's cost against an earlier commit, measured as issue 15 asks: `cargo bench
# --bench detector` built at BASE (a worktree) and at the working tree, run ROUNDS times: BASE
# with `--save-baseline before`, the working tree with `--baseline-lenient before`. Within a
# round each benchmark runs in both builds back to back, the two a minute apart rather than
# the whole suite's length, and which build goes first alternates from round to round: on a
# machine whose speed drifts from minute to minute, the pair sees the same machine. Prints
# each round's medians and their ratio, then the instructions a sample of both
# (`benches/support/push_profile.rs` under callgrind, fixed and jittered), which do not depend on what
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
# The working tree's benchmarks; one BASE does not have is measured alone.
mapfile -t benches < <("$work/head.bench" --bench --list | sed -n 's/: benchmark$//p')
# One benchmark in one build: BASE saves the baseline, the working tree compares with it.
# Either run writes the benchmark's `new/estimates.json`, so its median is kept at once, in
# $work/results/NAME/BENCHMARK.json.
run() {
  local name=$1 id=$2
  local flags=(--baseline-lenient before)
  [[ $name == base ]] && flags=(--save-baseline before)
  touch "$work/$name.log.start"
  "$work/$name.bench" --bench "${flags[@]}" "^$id\$" >"$work/$name.log" 2>&1 ||
    { cat "$work/$name.log"; exit 1; }
  # Criterion's directory for `detector/push/x` is `detector/push_x`.
  local dir=${id#detector/}
  dir=${dir//\//_}
  local estimates="$CRITERION_HOME/detector/$dir/new/estimates.json"
  # A benchmark BASE does not have leaves no estimates of its own run.
  if [[ -f $estimates && $estimates -nt $work/$name.log.start ]]; then
    mkdir -p "$work/results/$name"
    cp "$estimates" "$work/results/$name/$dir.json"
  fi
}
for round in $(seq "$rounds"); do
  rm -rf "$work/results"
  order=(base head)
  (( round % 2 == 0 )) && order=(head base)
  for id in "${benches[@]}"; do
    for name in "${order[@]}"; do
      run "$name" "$id"
    done
  done
  python3 - "$work/results" "$round" "$base_rev" "${order[0]}" <<'EOF'
import json, pathlib, sys
results, round_, base, first = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
def median(path):
    return json.loads(path.read_text())["median"]["point_estimate"]
first = base if first == "base" else "now"
print(f"round {round_} ({first} first): benchmark, {base} ns, now ns, now / {base}")
for path in sorted((results / "head").glob("*.json")):
    now = median(path)
    before = results / "base" / path.name
    if before.exists():
        print(f"  {path.stem:32} {median(before):8.1f} {now:8.1f} {now / median(before):6.3f}")
    else:
        print(f"  {path.stem:32} {'-':>8} {now:8.1f}")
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
