#!/usr/bin/env bash
# The CPU study of docs/results/cpu-2k.md: every method x 3 seeds at scale=cpu on HalfCheetah, and
# LapMCEnt / MAX / Random on the Panda scene. Resumable: re-running the same command completes
# only what is missing (each `bmbrl run` resumes its exploration from the transition log and
# skips the evaluation rows already written). Cells run seed by seed, so a partial study has
# every method at seed 0 first.
#   bash studies/cpu_study.sh                 # JOBS=2 runs at a time, one torch thread each
#   OUT=runs/study_cpu JOBS=1 bash studies/cpu_study.sh
#   python studies/report.py runs/study_cpu   # figures and tables into docs/results/
set -uo pipefail
OUT=${OUT:-runs/study_cpu}
JOBS=${JOBS:-2}
SEEDS=${SEEDS:-"0 1 2"}
HALFCHEETAH=${HALFCHEETAH:-"LapMCEnt LapMCRenyi MCDropEnt MCDropRenyi MAX EnsEnt LapLinEnt PERX Random SAC"}
# Methods run with env=panda, in the run dirs Panda_<method>/seed<k>.
PANDA=${PANDA:-"LapMCEnt MAX Random"}
mkdir -p "$OUT/logs"
for seed in $SEEDS; do
  for method in $HALFCHEETAH; do echo "$method $method $seed halfcheetah"; done
  for method in $PANDA; do echo "Panda_$method $method $seed panda"; done
done | xargs -P "$JOBS" -L 1 bash -c '
  name=$0; method=$1; seed=$2; env=$3; dir='"$OUT"'/$name/seed$seed
  start=$(date +%s)
  if bmbrl run "$method" env="$env" scale=cpu seed="$seed" progress=false run_dir="$dir" > '"$OUT"'/logs/${name}_seed$seed.log 2>&1; then
    echo "$(date +%H:%M:%S) done   $name seed $seed in $(( $(date +%s) - start )) s"
  else
    echo "$(date +%H:%M:%S) FAILED $name seed $seed (see '"$OUT"'/logs/${name}_seed$seed.log)"
  fi'
