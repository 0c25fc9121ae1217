#!/usr/bin/env bash
# Makes the shipped default scorers of one gripper: generates the pickable and reorientable datasets with the
# default data configs, trains both models with the default training configs, and exports them to
# assets/scorers/<kind>_<gripper>/. The pickable model trains on the GPU while the reorientable data is generated
# on the CPU cores.
#
#   scripts/train_default_scorers.sh GRIPPER PILES WORK [extra overrides for both trainings...]
#
# GRIPPER: i_shape or l_shape. PILES: a folder from `rb generate piles --n 1200` (the same piles the data configs
# would simulate from their seeds, made once). WORK: scratch folder for datasets and training workdirs.
# Summaries (dataset JSON, best checkpoint, metrics, learning curves) are copied beside the exported weights.
# Environment: WORKERS (default all cores), SCORERS (default assets/scorers), GEN_ARGS (extra data overrides).
set -euo pipefail
gripper=${1:?gripper (i_shape or l_shape)}
piles=${2:?piles folder}
work=${3:?work folder}
shift 3
rb="python3 -m rb.cli"
workers=${WORKERS:-$(nproc)}
scorers=${SCORERS:-assets/scorers}  # where the exported scorers go
# shellcheck disable=SC2206  # GEN_ARGS: extra data-config overrides for both datasets (tests use tiny seeds)
gen_args=(${GEN_ARGS:-})
# The two trainings may overlap on one GPU: each takes at most this share of its memory.
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.45}
mkdir -p "$work"

$rb generate pickable --out "$work/data_pickable_$gripper" --workers "$workers" \
  --config.gripper="$gripper" --config.piles="$piles" "${gen_args[@]}" >"$work/gen_pickable_$gripper.json" 2>"$work/gen_pickable_$gripper.log"
cat "$work/gen_pickable_$gripper.json"

train() {  # kind
  $rb train --config "configs/$1.py" --workdir "$work/train_$1_$gripper" \
    --config.data_dir="$work/data_$1_$gripper" "${@:2}" >"$work/train_$1_$gripper.log" 2>&1
  $rb export "$work/train_$1_$gripper" --out "$scorers/$1_$gripper"
  cp "$work/gen_$1_$gripper.json" "$scorers/$1_$gripper/dataset.json"
  cp "$work/train_$1_$gripper/best.json" "$scorers/$1_$gripper/best.json"
  cp "$work/train_$1_$gripper/metrics.jsonl" "$scorers/$1_$gripper/metrics.jsonl"
  cp "$work/train_$1_$gripper/curves.png" "$scorers/$1_$gripper/curves.png"
}

train pickable "$@" &
pick=$!
$rb generate reorientable --out "$work/data_reorientable_$gripper" --workers "$((workers > 2 ? workers - 2 : 1))" \
  --config.gripper="$gripper" --config.piles="$piles" "${gen_args[@]}" >"$work/gen_reorientable_$gripper.json" 2>"$work/gen_reorientable_$gripper.log"
cat "$work/gen_reorientable_$gripper.json"
train reorientable "$@"
wait "$pick"
tail -n 3 "$work"/train_*_"$gripper".log
