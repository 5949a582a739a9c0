#!/usr/bin/env bash
# The converged study of docs/results.md §10: D1 (config `converged`: 12,000 steps, four
# checkpoints, 16 paired seeds x 50 evaluation episodes per task; arms full-frame, full,
# random, oracle, robust), two training seeds at a time so that a study stopped early holds
# whole seeds. Resumable: finished runs (OUT/runs/*.json) are kept, so running this again
# continues where it stopped; the published runs (docs/results/converged/runs) are copied in
# first and every finished run is copied back, so a fresh clone resumes too (a run is reused
# only when its digest, which covers the dataset's fingerprint, matches).
#
# CONFIG=converged-long runs the extension instead: the same runs continued to 24,000 steps
# (warmup kept at 600), evaluated every 3,000 steps from 12,000 on, in the same OUT (so the
# collection is reused); VARIANTS narrows the arms (e.g. "full-frame,full").
#
#   benchmarks/metaworld/run_converged.sh            # from the repository root
#   OUT=/tmp/converged PYTHON=.venv/bin/python WORKERS=2 benchmarks/metaworld/run_converged.sh
#   CONFIG=converged-long VARIANTS=full-frame,full benchmarks/metaworld/run_converged.sh
set -euo pipefail
CONFIG=${CONFIG:-converged}
VARIANTS=${VARIANTS:-}
OUT=${OUT:-benchmarks/metaworld/bench-out/converged}
PYTHON=${PYTHON:-python}
WORKERS=${WORKERS:-2}
SEEDS=${SEEDS:-"0,1 2,3 4,5 6,7 8,9 10,11 12,13 14,15"}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}
bench() { "$PYTHON" -m frameskip_metaworld "$@"; }

PUBLISHED=docs/results/$CONFIG/runs
case $CONFIG in  # the budget in the run ids of this configuration (both share OUT/runs)
  converged) BUDGET=12000 ;;
  converged-long) BUDGET=24000 ;;
  *) echo "CONFIG must be converged or converged-long, got $CONFIG" >&2; exit 2 ;;
esac
mkdir -p "$OUT/runs" "$PUBLISHED"
cp -n "$PUBLISHED"/*.json "$OUT/runs/" 2>/dev/null || true
start=$(date +%s)
for seeds in $SEEDS; do
  echo "== $(date +%H:%M:%S) $CONFIG seeds $seeds (load: $(cut -d' ' -f1-3 /proc/loadavg))"
  bench run --config "$CONFIG" --out "$OUT" --seeds "$seeds" --workers "$WORKERS" --no-table \
    ${VARIANTS:+--variants "$VARIANTS"}
  cp "$OUT"/runs/*-s"$BUDGET"-seed*.json "$PUBLISHED/"
done
echo "== study wall time: $(( $(date +%s) - start )) s"
