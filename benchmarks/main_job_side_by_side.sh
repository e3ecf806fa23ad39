#!/usr/bin/env bash
# The README's main job from fresh clones of each COMMIT, one after the other in one sitting (so a change of the
# machine's speed shows in both): `bash install.sh`, then `.venv/bin/tgm ablate --preset quick`, each clone with
# its own fresh TGM_CACHE. One JSON line per commit, to stdout and OUT_DIR/results.jsonl.
#   bash benchmarks/main_job_side_by_side.sh COMMIT [COMMIT ...]      (OUT_DIR: /tmp/mj unless set)
set -uo pipefail
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
out=${OUT_DIR:-/tmp/mj}
mkdir -p "$out"
for C in "$@"; do
  d=$out/$C; rm -rf "$d"; git clone -q "$repo" "$d" && git -C "$d" checkout -q "$C" || exit 1
  cd "$d"
  export TGM_CACHE=$d/cache
  t0=$(date +%s); bash install.sh > install.log 2>&1; t1=$(date +%s)
  .venv/bin/tgm ablate --preset quick > ablate.log 2>&1; rc=$?; t2=$(date +%s)
  echo "{\"commit\": \"$C\", \"install_s\": $((t1-t0)), \"ablate_s\": $((t2-t1)), \"total_s\": $((t2-t0)), \"rc\": $rc, \"finished\": \"$(date -u +%FT%TZ)\"}" | tee -a "$out/results.jsonl"
  cd /tmp
done
