#!/usr/bin/env bash
# Makes the shipped default scorers. For each JOB (<kind>_<gripper>: pickable_i_shape, reorientable_i_shape,
# pickable_l_shape, reorientable_l_shape; default: all four, in that order) it generates the dataset with the default
# data config (configs of rb.datagen), then trains with the default training config (configs/<kind>.py) and exports
# to assets/scorers/JOB/. A job trains on the GPU in the background while the next job's dataset is generated on the
# CPU cores; the script waits for all trainings at the end.
#
#   scripts/train_default_scorers.sh PILES WORK [JOB...]
#
# PILES: a folder from `rb generate piles --n 1200` (the same piles the data configs would simulate from their
# seeds, made once). WORK: scratch folder for datasets and training workdirs.
# Summaries (dataset JSON, best checkpoint, metrics, learning curves) are copied beside the exported weights.
# Environment: WORKERS (default all cores), SCORERS (default assets/scorers), GEN_ARGS (extra data-config overrides
# for every dataset), TRAIN_ARGS (extra training-config overrides for every training).
set -euo pipefail
piles=${1:?piles folder}
work=${2:?work folder}
shift 2
jobs_list=("$@")
[ ${#jobs_list[@]} -gt 0 ] || jobs_list=(pickable_i_shape reorientable_i_shape pickable_l_shape reorientable_l_shape)
rb="python3 -m rb.cli"
workers=${WORKERS:-$(nproc)}
scorers=${SCORERS:-assets/scorers}
# shellcheck disable=SC2206  # word-split override lists (tests use tiny seeds)
gen_args=(${GEN_ARGS:-})
# shellcheck disable=SC2206
train_args=(${TRAIN_ARGS:-})
# Trainings may overlap on one GPU (up to all four): each takes at most this share of its memory.
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.2}
seen=" "
for job in "${jobs_list[@]}"; do
  case $job in
    pickable_i_shape | reorientable_i_shape | pickable_l_shape | reorientable_l_shape) ;;
    *) echo "unknown job $job (expected <pickable|reorientable>_<i_shape|l_shape>)" >&2 && exit 2 ;;
  esac
  [[ $seen == *" $job "* ]] && echo "job $job named twice" >&2 && exit 2
  seen="$seen$job "
done
mkdir -p "$work"

train() {  # job kind
  $rb train --config "configs/$2.py" --workdir "$work/train_$1" \
    --config.data_dir="$work/data_$1" ${train_args[@]+"${train_args[@]}"} >"$work/train_$1.log" 2>&1
  $rb export "$work/train_$1" --out "$scorers/$1"
  cp "$work/gen_$1.json" "$scorers/$1/dataset.json"
  for f in best.json metrics.jsonl curves.png; do cp "$work/train_$1/$f" "$scorers/$1/$f"; done
}

pids=()
# A failed dataset stops the script: stop the trainings still running too.
trap 'for p in ${pids[@]+"${pids[@]}"}; do pkill -P "$p" 2>/dev/null; kill "$p" 2>/dev/null || true; done' ERR
for job in "${jobs_list[@]}"; do
  kind=${job%%_*}
  gripper=${job#*_}
  w=$workers
  [ ${#pids[@]} -eq 0 ] || w=$((workers > 2 ? workers - 2 : 1))  # leave cores to the running training
  $rb generate "$kind" --out "$work/data_$job" --workers "$w" --config.gripper="$gripper" --config.piles="$piles" \
    ${gen_args[@]+"${gen_args[@]}"} >"$work/gen_$job.json" 2>"$work/gen_$job.log"
  cat "$work/gen_$job.json"
  train "$job" "$kind" &
  pids+=($!)
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
for job in "${jobs_list[@]}"; do tail -n 3 "$work/train_$job.log"; done
exit $status
