#!/usr/bin/env bash
# Evidence III (issue 33; docs/results/evidence-3.md): the paper's claims at 20k real steps
# on the authors' 19-D HalfCheetah, scored by the CPU presets' MPC solver, 3 real episodes per
# (step, task) at 2k, 10k and 20k steps, seeds 0-2 on paired warm-ups (every method of a seed
# starts from the seed's warm-up stream):
#   LapMCEnt      the authors' settings at scale=cpu20k;
#   LapMCEnt_q    with the quickstart's three departures (mean imagination, stochastic
#                 deployment, squash temperature 10);
#   NoUtility     the same departures with the utility scaled to ~0: SAC then maximises its
#                 entropy bonus alone (the max-entropy control);
#   MAX, Random, and model-free SAC (2 x 256, 20k real steps per task).
# Then LapMCEnt at seed 3 (outside the study), and the Panda scene at 2k steps (scale=cpu):
# LapMCEnt, MAX and Random, seeds 0-2, in the run dirs Panda_<method>/seed<k>.
# Each name is the run's `method`, so the report keeps the variants apart.
#
# Resumable: re-running the same command completes only what is missing (each `bmbrl run`
# resumes its exploration from the transition log and skips the evaluation rows already
# written; the model-free SAC skips its finished tasks), so a session's end only pauses it; a
# cell whose run dir was lost starts over. Cells run seed by seed, the longest first, so that a
# partial study has every method at seed 0 first and the two job slots stay busy.
#   bash studies/evidence3.sh                 # JOBS=2 runs at a time, one torch thread each
#   SEEDS="0" bash studies/evidence3.sh       # one seed's cells only
#   SEEDS=0 METHODS="NoUtility MAX" EXTRA= PANDA= bash studies/evidence3.sh   # some cells (empty: none)
# Run dirs do not outlive a session on the project's machines: archive each finished cell's
# small files (results, coverage occupancy, timings) into the repository, where the report
# reads them beside the run dirs:
#   python studies/report.py runs/evidence3 --archive docs/results/evidence3/cells
#   python studies/report.py docs/results/evidence3/cells --out docs/results/evidence3
set -uo pipefail
OUT=${OUT:-runs/evidence3}
JOBS=${JOBS:-2}
SEEDS=${SEEDS:-"0 1 2"}
METHODS=${METHODS-"LapMCEnt LapMCEnt_q NoUtility MAX SAC Random"}
EXTRA=${EXTRA-"LapMCEnt:3"}
PANDA=${PANDA-"LapMCEnt MAX Random"}
mkdir -p "$OUT/logs"
{
  for seed in $SEEDS; do
    for method in $METHODS; do echo "$method $seed halfcheetah"; done
  done
  for cell in $EXTRA; do echo "${cell%%:*} ${cell##*:} halfcheetah"; done
  for seed in $SEEDS; do
    for method in $PANDA; do echo "$method $seed panda"; done
  done
} | xargs -P "$JOBS" -L 1 bash -c '
  name=$0; seed=$1; env=$2
  departures=("exploration.policy.sampling=mean" "exploration.deploy=stochastic" "exploration.utility.squash_temperature=10")
  case $name in
    LapMCEnt_q) recipe=LapMCEnt; extra=("${departures[@]}") ;;
    NoUtility) recipe=LapMCEnt; extra=("${departures[@]}" "exploration.utility.squash_scale=1e-6") ;;
    # Model-free SAC gets the usual HalfCheetah width (the in-model task agents train 2 x 64).
    SAC) recipe=SAC; extra=("evaluation.policy.sac.hidden_sizes=[256,256]") ;;
    *) recipe=$name; extra=() ;;
  esac
  if [ "$env" = panda ]; then scale=cpu; cell=Panda_$name; else scale=cpu20k; cell=$name; fi
  dir='"$OUT"'/$cell/seed$seed; log=${cell}_seed$seed
  start=$(date +%s)
  if bmbrl run "$recipe" method="$name" env="$env" scale="$scale" seed="$seed" progress=false run_dir="$dir" \
      evaluation.episodes=3 "${extra[@]}" >> '"$OUT"'/logs/$log.log 2>&1; then
    echo "$(date +%H:%M:%S) done   $cell seed $seed in $(( $(date +%s) - start )) s"
  else
    echo "$(date +%H:%M:%S) FAILED $cell seed $seed (see '"$OUT"'/logs/$log.log)"
  fi' | tee -a "$OUT/study.log"
