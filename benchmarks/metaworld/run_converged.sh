#!/usr/bin/env bash
# The converged study of docs/results.md §10: D1 (config `converged`: 12,000 steps, four
# checkpoints, 16 paired seeds x 50 evaluation episodes per task; arms full-frame, full,
# random, oracle, robust), two training seeds at a time so that a study stopped early holds
# whole seeds. Resumable: finished runs (OUT/runs/*.json) are kept, so running this again
# continues where it stopped; the published runs (docs/results/converged/runs) are copied in
# first and every finished run is copied back, so a fresh clone resumes too (a run is reused
# only when its digest, which covers the dataset's fingerprint, matches).
#
#   benchmarks/metaworld/run_converged.sh            # from the repository root
#   OUT=/tmp/converged PYTHON=.venv/bin/python WORKERS=2 benchmarks/metaworld/run_converged.sh
set -euo pipefail
OUT=${OUT:-benchmarks/metaworld/bench-out/converged}
PYTHON=${PYTHON:-python}
WORKERS=${WORKERS:-2}
SEEDS=${SEEDS:-"0,1 2,3 4,5 6,7 8,9 10,11 12,13 14,15"}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}
bench() { "$PYTHON" -m frameskip_metaworld "$@"; }

PUBLISHED=docs/results/converged/runs
mkdir -p "$OUT/runs" "$PUBLISHED"
cp -n "$PUBLISHED"/*.json "$OUT/runs/" 2>/dev/null || true
start=$(date +%s)
for seeds in $SEEDS; do
  echo "== $(date +%H:%M:%S) converged seeds $seeds (load: $(cut -d' ' -f1-3 /proc/loadavg))"
  bench run --config converged --out "$OUT" --seeds "$seeds" --workers "$WORKERS" --no-table
  cp "$OUT"/runs/*.json "$PUBLISHED/"
done
echo "== study wall time: $(( $(date +%s) - start )) s"
