#!/usr/bin/env bash
# The trade-off study of docs/results.md §11: the success-retention curve on D1 (config
# `tradeoff`, sharing OUT with the converged study of §10, whose full-frame, random and
# `full` runs at r = 0.2 it reuses) and the idle-heavy collection D4 (config `idle`), two
# training seeds at a time, alternating D4 and D1, two runs in parallel. Resumable: finished
# runs (OUT/runs/*.json) are kept, and the published runs (docs/results/<config>/runs) are
# copied in first and every finished run is copied back, so a fresh clone resumes too (a
# run is reused only when its digest, which covers the dataset's fingerprint, matches).
#
#   benchmarks/metaworld/run_tradeoff.sh                       # from the repository root
#   SEEDS="8,9 10,11" ONLY=idle VARIANTS=full-frame,coverage benchmarks/metaworld/run_tradeoff.sh
# (seeds 8-15: the extension of §11.1's sequential rule; `frameskip bench tradeoff` lists
# the comparisons it extends, and ARMS names their arms:)
#   SEEDS="8,9 10,11 12,13 14,15" ONLY=tradeoff \
#     ARMS=coverage@0.05,random@0.05,coverage@0.2,idle-trim benchmarks/metaworld/run_tradeoff.sh
set -euo pipefail
PYTHON=${PYTHON:-python}
WORKERS=${WORKERS:-2}
SEEDS=${SEEDS:-"0,1 2,3 4,5 6,7"}
ONLY=${ONLY:-}            # idle or tradeoff: one collection only
VARIANTS=${VARIANTS:-}    # narrows the arms (variant names)
ARMS=${ARMS:-}            # only these arms, as the tables name them (random@0.27, idle-trim)
D1_OUT=${D1_OUT:-benchmarks/metaworld/bench-out/converged}
D4_OUT=${D4_OUT:-benchmarks/metaworld/bench-out/idle}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}

run_config() {  # config out seeds
  local config=$1 out=$2 seeds=$3 published=docs/results/$1/runs
  mkdir -p "$out/runs" "$published"
  cp -n "$published"/*.json "$out/runs/" 2>/dev/null || true
  [ "$config" = tradeoff ] && { cp -n docs/results/converged/runs/*-s12000-*.json "$out/runs/" 2>/dev/null || true; }
  echo "== $(date +%H:%M:%S) $config seeds $seeds (load: $(cut -d' ' -f1-3 /proc/loadavg))"
  "$PYTHON" -m frameskip_metaworld run --config "$config" --out "$out" --seeds "$seeds" \
    --workers "$WORKERS" --no-table ${VARIANTS:+--variants "$VARIANTS"} ${ARMS:+--only-arms "$ARMS"}
  # publish this configuration's runs (not the converged study's, which it only reads)
  "$PYTHON" - "$config" "$out" "$published" <<'PY'
import shutil, sys
from pathlib import Path
from frameskip_metaworld.config import get_config
from frameskip_metaworld.runner import run_file_name
from frameskip_metaworld.tradeoff import EXTEND_SEEDS
cfg, out, published = get_config(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
cfg = cfg.replace(seeds=tuple(range(EXTEND_SEEDS)))  # the extension's seeds too
# D1 shares OUT with the converged study: the runs published there are not copied again
# (D4's runs have the same names but their own OUT, and are all published)
shared = Path("docs/results/converged/runs") if cfg.name == "tradeoff" else None
for spec in cfg.runs():
    src = out / "runs" / run_file_name(spec, cfg)
    if src.is_file() and not (shared and (shared / src.name).is_file()):
        shutil.copy2(src, published / src.name)
PY
}

start=$(date +%s)
for seeds in $SEEDS; do
  [ "$ONLY" != tradeoff ] && run_config idle "$D4_OUT" "$seeds"
  [ "$ONLY" != idle ] && run_config tradeoff "$D1_OUT" "$seeds"
done
echo "== study wall time: $(( $(date +%s) - start )) s"
