#!/usr/bin/env bash
# The 20k study of docs/results/20k.md ("20k real steps"): LapMCEnt, MAX, LapLinEnt and Random at
# scale=cpu20k on HalfCheetah, seeds 0-2 (every method of a seed starts from the seed's warm-up:
# the warm-up actions are the seed's own stream), model-free SAC for 20k real steps per task, and
# one cell re-run at a seed outside the study (EXTRA). Resumable: re-running the same command
# completes only what is missing (each `bmbrl run` resumes its exploration from the transition log
# and skips the evaluation rows already written; the model-free SAC skips its finished tasks), so
# a session's end only pauses it. Cells run seed by seed, the longest first, so that a partial
# study has every method at seed 0 first and the two job slots stay busy.
#   bash studies/study_20k.sh                 # JOBS=2 runs at a time, one torch thread each
#   OUT=runs/study_20k JOBS=1 bash studies/study_20k.sh
#   python studies/report.py runs/study_20k --out docs/results/20k
# The learnability check of the evaluation budget is its own script: python studies/learnability.py
set -uo pipefail
OUT=${OUT:-runs/study_20k}
JOBS=${JOBS:-2}
SEEDS=${SEEDS:-"0 1 2"}
METHODS=${METHODS:-"LapLinEnt MAX LapMCEnt SAC Random"}
# method:seed cells run after the study's own (the outside-seed re-run of docs/results/20k.md).
EXTRA=${EXTRA:-"LapMCEnt:3"}
mkdir -p "$OUT/logs"
{
  for seed in $SEEDS; do
    for method in $METHODS; do echo "$method $seed"; done
  done
  for cell in $EXTRA; do echo "${cell%%:*} ${cell##*:}"; done
} | xargs -P "$JOBS" -L 1 bash -c '
  method=$0; seed=$1; dir='"$OUT"'/$method/seed$seed
  # Model-free SAC gets the usual HalfCheetah width (the task agents train 2 x 64 in the model),
  # and 3 real episodes per evaluation: they cost one policy, not three.
  extra=(); [ "$method" = SAC ] && extra=("evaluation.policy.sac.hidden_sizes=[256,256]" "evaluation.episodes=3")
  start=$(date +%s)
  if bmbrl run "$method" scale=cpu20k seed="$seed" progress=false run_dir="$dir" "${extra[@]}" >> '"$OUT"'/logs/${method}_seed$seed.log 2>&1; then
    echo "$(date +%H:%M:%S) done   $method seed $seed in $(( $(date +%s) - start )) s"
  else
    echo "$(date +%H:%M:%S) FAILED $method seed $seed (see '"$OUT"'/logs/${method}_seed$seed.log)"
  fi'
