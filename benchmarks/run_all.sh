#!/usr/bin/env bash
# Every benchmark under benchmarks/ once, with its default arguments, one after another, each
# output in LOGDIR/<name>.log beside the 1-min load average before and after it and its wall
# time (LOGDIR/summary.txt). Every figure of the README's performance section and of
# docs/guide/performance.md comes from one such run: run it on a machine with nothing else
# running (the Meta-World study paused) and quote the load it prints.
#
#   benchmarks/run_all.sh [LOGDIR]          # make bench-all
#   ONLY="core cache" benchmarks/run_all.sh  # a subset
set -uo pipefail
PYTHON=${PYTHON:-python}
LOGDIR=${1:-bench-logs/$(date +%Y%m%d-%H%M%S)}
ONLY=${ONLY:-"core cache scale dataloader framestore rlds vac"}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}
mkdir -p "$LOGDIR"
summary=$LOGDIR/summary.txt
echo "commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown), $(nproc) CPUs, $(date -u +%FT%TZ)" | tee "$summary"
failed=0
for name in $ONLY; do
  script=benchmarks/bench_$name.py
  [ -f "$script" ] || { echo "no benchmark $script" | tee -a "$summary"; failed=1; continue; }
  before=$(cut -d' ' -f1 /proc/loadavg) start=$(date +%s)
  "$PYTHON" "$script" >"$LOGDIR/$name.log" 2>&1
  rc=$?
  line="$name: rc $rc, $(( $(date +%s) - start )) s, load $before -> $(cut -d' ' -f1 /proc/loadavg)"
  echo "$line" | tee -a "$summary"
  [ "$rc" = 0 ] || failed=1
done
exit $failed
