#!/usr/bin/env bash
# Flat sampling profiles of the learner's update (b 16000 / m 400 and b 2000 / m 50) and of one
# environment's physics, written to bench/profiles/*.txt (docs/learner-profile.md reads them).
# perf samples cpu-clock, so it needs no hardware counters; it comes from Debian's linux-perf.
# Usage: scripts/profile.sh [BIN_DIR]   (default target/release, built by `make build`)
set -euo pipefail
bin=${1:-target/release}
command -v perf >/dev/null || { echo "profile.sh: perf is not installed (apt-get install linux-perf)" >&2; exit 2; }
out=bench/profiles
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
header() {
  echo "# $1"
  echo "# commit $(git rev-parse --short=12 HEAD)$(git diff --quiet HEAD -- common learner actor || echo ' (uncommitted changes)')"
  echo "# $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), $(nproc) cores, load $(cut -d' ' -f1 /proc/loadavg) at the start, $(date -u +%FT%TZ)"
  echo "# self time by symbol, share of cpu-clock samples (perf report --no-children --sort symbol)"
}
profile() { # NAME DESCRIPTION COMMAND...
  local name=$1 what=$2; shift 2
  perf record -q -e cpu-clock -F 1999 -o "$tmp/$name.data" "$@" >/dev/null 2>&1
  perf report -i "$tmp/$name.data" --no-children --sort symbol --stdio > "$tmp/$name.report" 2>/dev/null
  { header "$what: $*"; awk '!/^#/ && NF { print; if (++n == 40) exit }' "$tmp/$name.report"; } > "$tmp/$name.txt"
  mv "$tmp/$name.txt" "$out/$name.txt"
  echo "wrote $out/$name.txt"
}
profile learner-b16000 "learner update, b 16000 / m 400 (δt 2)" "$bin/learner_bench" --only-batch 16000 --reps 30
profile learner-b2000 "learner update, b 2000 / m 50 (δt 16)" "$bin/learner_bench" --only-batch 2000 --reps 100
profile env-physics "physics, every task and dynamics, one thread" "$bin/env_bench" --seconds 2 --out "$tmp/env"
