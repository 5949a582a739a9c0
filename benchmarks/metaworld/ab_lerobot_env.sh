#!/usr/bin/env bash
# `frameskip ab` end to end through LeRobot's own training and its own Meta-World evaluation
# (env.type=metaworld), on the CPU: scripted-expert demonstrations recorded with that
# environment's features (agent_pos, 480 px corner2 camera), a small ACT, full-frame against
# `random` at r = 0.3, two paired seeds, STEPS training steps, EPISODES evaluation episodes
# per run. Resumable: run it again and finished runs are reused (docs/guide/ab.md).
#
#   benchmarks/metaworld/ab_lerobot_env.sh                  # from the repository root
#   OUT=/tmp/ab STEPS=200 EPISODES=2 benchmarks/metaworld/ab_lerobot_env.sh
set -euo pipefail
OUT=${OUT:-benchmarks/metaworld/bench-out/ab-lerobot-env}
PYTHON=${PYTHON:-.venv/bin/python}
DEMOS=${DEMOS:-8}
STEPS=${STEPS:-200}
EPISODES=${EPISODES:-2}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
export FRAMESKIP_CACHE_DIR=${FRAMESKIP_CACHE_DIR:-$OUT/caches}
[ -d "$OUT/data" ] || "$PYTHON" -m frameskip_metaworld lerobot-env-data "$OUT/data" --demos "$DEMOS"
"$PYTHON" -m frameskip ab --dataset="$OUT/data" --out="$OUT/study" --preset=random --ratios=0.3 \
  --seeds=2 --steps="$STEPS" --warmup-steps=20 --save-freq=100 \
  --policy.type=act --policy.device=cpu --policy.push_to_hub=false \
  --policy.pretrained_backbone_weights=null --policy.chunk_size=8 --policy.n_action_steps=8 \
  --policy.dim_model=32 --policy.n_heads=2 --policy.dim_feedforward=64 \
  --policy.n_encoder_layers=1 --policy.n_decoder_layers=1 --policy.n_vae_encoder_layers=1 \
  --policy.latent_dim=4 --policy.optimizer_lr=1e-4 --batch_size=4 --num_workers=0 \
  --wandb.enable=false --env.type=metaworld --env.task=pick-place-v3 \
  --eval.n_episodes="$EPISODES" --eval.batch_size=1
