#!/usr/bin/env bash
# The regime study of docs/results.md: D1 (config `rich`) and D2 (config `limited`),
# interleaved two training seeds at a time so that a study stopped early has both regimes
# at the same seeds. Resumable: finished runs (OUT/<config>/runs/*.json) are kept, so
# running this again continues where it stopped. Then the tables, JSON and curve plots.
#
#   benchmarks/metaworld/run_study.sh            # from the repository root
#   OUT=/tmp/study PYTHON=.venv/bin/python benchmarks/metaworld/run_study.sh
set -euo pipefail
OUT=${OUT:-benchmarks/metaworld/bench-out/study}
PYTHON=${PYTHON:-python}
SEEDS=${SEEDS:-"0,1 2,3 4,5 6,7"}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}
bench() { "$PYTHON" -m frameskip_metaworld "$@"; }

start=$(date +%s)
for seeds in $SEEDS; do
  for config in rich limited; do
    echo "== $(date +%H:%M:%S) $config seeds $seeds (load: $(cut -d' ' -f1-3 /proc/loadavg))"
    bench run --config "$config" --out "$OUT/$config" --seeds "$seeds" --no-table
  done
done
echo "== study wall time: $(( $(date +%s) - start )) s"
all=$(echo $SEEDS | tr ' ' ',')
for config in rich limited; do
  bench table --config "$config" --out "$OUT/$config" --seeds "$all" \
    --json-dir "docs/results/$config" --plot "docs/images/curves-$config.png" \
    --markdown "$OUT/$config.md"
done
