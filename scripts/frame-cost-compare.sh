#!/usr/bin/env bash
# The frame-cost benchmark of an earlier build and of this one, side by side
# in one run (issue 18): both builds' `tests/frame_cost.rs` binaries are
# built (the old one in a git worktree of OLD_REV, sharing this target
# directory's dependencies), then run in turn ROUNDS times each, old and new
# alternating so that a slow spell of the machine falls on both. Each figure
# is the median of its rounds' medians.
#
#   scripts/frame-cost-compare.sh OLD_REV [ROUNDS]     (make frame-compare OLD=rev)
set -euo pipefail
OLD_REV=${1:?usage: scripts/frame-cost-compare.sh OLD_REV [ROUNDS]}
ROUNDS=${2:-3}
ROOT=$(git rev-parse --show-toplevel)
cd "$ROOT"
export CARGO_TARGET_DIR="$ROOT/target"
# lavapipe and egui's kittest renderer want a runtime dir
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
WT="$ROOT/target/frame-compare/old"
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT

bench_binary() { # the benchmark's executable, built in the current directory
  # since issue 26 the integration tests are one binary, `it` (tests/main.rs);
  # before, frame_cost.rs was a binary of its own
  local target=frame_cost
  [ -f tests/main.rs ] && target=it
  cargo test --release --locked -p dissector-console --test "$target" --no-run --message-format=json 2>/dev/null |
    grep '"executable":"[^"]' | grep "/$target-" | sed 's/.*"executable":"\([^"]*\)".*/\1/' | tail -1
}

old_sha=$(git rev-parse --short "$OLD_REV")
new_sha=$(git rev-parse --short HEAD)
dirty=""
git diff --quiet HEAD -- app core shaders vendor tests || dirty=" + uncommitted changes"
echo "frame-cost-compare: old $old_sha, new $new_sha$dirty; $ROUNDS rounds each, alternating"
rm -rf "$WT"
git worktree prune
git worktree add -q --detach "$WT" "$OLD_REV"
echo "frame-cost-compare: building the old benchmark (in $WT)"
# The old build shares the target directory (its dependencies are built
# once), and its workspace crates land where this tree's do: its binary is
# copied out, and the worktree is gone before this tree is built again
# (cargo then finds the old build's sources missing and rebuilds).
built=$(cd "$WT" && bench_binary)
[ -x "$built" ] || { echo "frame-cost-compare: the old build failed" >&2; exit 1; }
cp "$built" "$OUT/old-bench"
OLD_BIN="$OUT/old-bench"
git worktree remove --force "$WT"
echo "frame-cost-compare: building the new benchmark"
NEW_BIN=$(bench_binary)
[ -x "$NEW_BIN" ] || { echo "frame-cost-compare: the new build failed" >&2; exit 1; }

for k in $(seq 1 "$ROUNDS"); do
  for which in old new; do
    bin=$OLD_BIN; [ "$which" = new ] && bin=$NEW_BIN
    # a substring filter: `milliseconds_per_` names the same tests in the
    # old binary and in `frame_cost::` of the new one
    "$bin" --ignored --nocapture --test-threads 1 milliseconds_per_ 2>/dev/null >> "$OUT/$which" || {
      echo "frame-cost-compare: the $which benchmark failed" >&2; exit 1; }
  done
  echo "frame-cost-compare: round $k of $ROUNDS done"
done

# one figure a line: "key<TAB>ms"
figures() {
  awk '
    /^rung [0-9]+: 3D view/ {
      match($0, /3D view [0-9]+x[0-9]+ px median [0-9.]+/); a = substr($0, RSTART, RLENGTH); split(a, f, " ")
      print "3D view alone, " f[3] " px\t" f[6]
      match($0, /endoscope [0-9]+x[0-9]+ px median [0-9.]+/); a = substr($0, RSTART, RLENGTH); split(a, f, " ")
      print "simulated endoscope alone, " f[2] " px\t" f[5]
    }
    /^rung [0-9]+ \(3D view/ {
      match($0, /^rung [0-9]+ \([^)]*\)/); key = substr($0, RSTART, RLENGTH)
      match($0, /GPU median [0-9.]+/); split(substr($0, RSTART, RLENGTH), f, " ")
      print "console frame, " key "\t" f[3]
    }
    /frame parts at rung 0/ {
      n = split("egui alone ([0-9.]+)|3D view.s callback .([0-9.]+)|endoscope.s .([0-9.]+)|whole frame ([0-9.]+)", pat, "|")
      split("frame at rung 0: egui alone (no callback)|frame at rung 0: the 3D view callback adds|frame at rung 0: the endoscope callback adds|frame at rung 0: whole", name, "|")
      for (i = 1; i <= n; i++) {
        p = pat[i]; sub(/\(\[0-9\.\]\+\)/, "", p)
        if (match($0, p "[0-9.]+")) { v = substr($0, RSTART, RLENGTH); sub(/.*[^0-9.]/, "", v); print name[i] "\t" v }
      }
    }
    /^console frame 1280x800/ { match($0, /GPU median [0-9.]+/); split(substr($0, RSTART, RLENGTH), f, " "); print "console frame, the budget left free from rung 2\t" f[3] }
  '
}
# the test harness prints "test name ... " before a test's first line
for which in old new; do
  sed 's/^test milliseconds_per_[a-z_]* \.\.\. //' "$OUT/$which" | figures > "$OUT/$which.f"
done

median() { sort -n | awk '{ v[NR] = $1 } END { if (NR) print v[int((NR + 1) / 2)]; else print "" }'; }
echo
echo "processor: $(lscpu | sed -n 's/^Model name: *//p' | head -1), $(nproc) CPUs; adapter: $(grep -h -o 'adapter: .*' "$OUT/new" | head -1 | sed 's/adapter: //')"
printf '%-62s %10s %10s %8s\n' "median ms (of $ROUNDS rounds)" "old $old_sha" "new" "new/old"
cut -f1 "$OUT/new.f" | awk '!seen[$0]++' | while IFS= read -r key; do
  o=$(awk -F'\t' -v k="$key" '$1 == k { print $2 }' "$OUT/old.f" | median)
  n=$(awk -F'\t' -v k="$key" '$1 == k { print $2 }' "$OUT/new.f" | median)
  ratio=""
  [ -n "$o" ] && [ -n "$n" ] && ratio=$(awk -v o="$o" -v n="$n" 'BEGIN { printf "%.2f", n / o }')
  printf '%-62s %10s %10s %8s\n' "$key" "${o:--}" "${n:--}" "$ratio"
done
echo "(- : a figure the old benchmark does not print)"
