#!/bin/sh
# Paper profile: params.yaml with these overrides, as one DVC experiment (hours on 2 cores):
# 26,000 tasks attempted (about 25,000 valid trajectories, the paper's size), the shipped models'
# training (the `train` section becomes `train_ship`) and the paper's 500-task benchmark with the
# full encoding sweep, every method and a 5 cm workspace grid.
#   make repro-paper            or   sh profiles/paper.sh [dvc exp run arguments, e.g. label]
# tests/test_params.py checks that every key set here exists in params.yaml.
set -e
cd "$(dirname "$0")/.."
exec dvc exp run \
  -S data.n_tasks=26000 \
  -S train.steps=4000 \
  -S train.warmup_steps=150 \
  -S train.log_every=100 \
  -S evaluate.n_tasks=500 \
  -S evaluate.sweep_tasks=50 \
  -S 'evaluate.sweep_payloads=[0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17,18]' \
  -S evaluate.workspace_spacing_m=0.05 \
  -S 'evaluate.workspace_payloads=[0.0,1.0,2.0,3.0,4.0,5.0,6.0,7.0,8.0,9.0,10.0,11.0,12.0]' \
  -S 'evaluate.methods=[diffusion-ddim/one-hot,diffusion-ddim/numeric,diffusion-ddim/less-than,diffusion-ddim/supported-range/less-than,diffusion-ddim/supported-range/one-hot,diffusion-ddpm/one-hot,plan-filter,toppra-torque,toppra-torque-jerk,ompl-refine,slsqp,kinodynamic-rrt]' \
  -S evaluate.record_tasks=5 \
  "$@"
