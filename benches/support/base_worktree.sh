# Sourced by the scripts that compare the working tree with an earlier commit: sets `root`
# (the repository) and `work` (a scratch directory, removed on exit), and checks `base_rev`
# out at `$work/base` (a worktree, removed on exit).
root=$(git rev-parse --show-toplevel)
work=$(mktemp -d)
cleanup() {
  git -C "$root" worktree remove --force "$work/base" >/dev/null 2>&1 || true
  rm -rf "$work"
}
trap cleanup EXIT
git -C "$root" worktree add --detach "$work/base" "$base_rev" >/dev/null 2>&1
