#!/usr/bin/env bash
# The explorer factorial at 20k (issue 43, item 4; docs/results/evidence-4.md, "Evidence IV"): which of the
# ingredients that MAX and LapMCEnt differ in decides the coverage. Every cell is one recipe at
# scale=cpu20k with one ingredient swapped, on the authors' 19-D HalfCheetah, seeds 0-2 on paired
# warm-ups, 3 real episodes per (step, task), scored by the presets' solver:
#   LapJRD        LapMCEnt with MAX's utility (JRD, unsquashed, variance decay 0.1)
#   EnsEnt        LapMCEnt with MAX's model (the 8-member ensemble)
#   LapMCEnt_ts1  LapMCEnt with MAX's imagination (TS1)
#   LapMCEnt_m1   LapMCEnt without the authors' noise multiplier (x1 instead of x5)
#   MAX_moments   MAX with LapMCEnt's imagination (moment-matched)
#   LapMCEnt, MAX, Random   the parents, run again (Evidence III's run dirs are gone)
# Run from a frozen checkout (a git worktree at the commit that wrote the rule), one torch
# thread per cell. Resumable: re-running the same command completes only what is missing (each
# `bmbrl run` resumes its exploration from the transition log and skips the evaluation rows
# already written). Run dirs do not outlive a session: archive each finished cell's small files
# with studies/report.py --archive (as Evidence III does) before the session ends.
#   bash studies/explorer_factorial.sh                       # JOBS=2 cells at a time
#   SEEDS=0 CELLS="EnsEnt LapMCEnt_ts1" bash studies/explorer_factorial.sh
set -uo pipefail
OUT=${OUT:-runs/explorer_factorial}
JOBS=${JOBS:-2}
SEEDS=${SEEDS:-"0 1 2"}
CELLS=${CELLS:-"LapJRD EnsEnt LapMCEnt_ts1 LapMCEnt_m1 MAX_moments LapMCEnt MAX Random"}
mkdir -p "$OUT/logs"
for seed in $SEEDS; do for cell in $CELLS; do echo "$cell $seed"; done; done | xargs -P "$JOBS" -L 1 bash -c '
  cell=$0; seed=$1
  case $cell in
    LapJRD) recipe=LapMCEnt; extra=("exploration.utility.name=jrd" "exploration.utility.squash=false" "exploration.utility.decay=0.1") ;;
    EnsEnt) recipe=EnsEnt; extra=() ;;
    LapMCEnt_ts1) recipe=LapMCEnt; extra=("exploration.policy.sampling=ts1") ;;
    LapMCEnt_m1) recipe=LapMCEnt; extra=("exploration.model.noise_multiplier=1.0") ;;
    MAX_moments) recipe=MAX; extra=("exploration.policy.sampling=moments") ;;
    LapMCEnt|MAX|Random) recipe=$cell; extra=() ;;
    *) echo "unknown cell $cell"; exit 1 ;;
  esac
  dir='"$OUT"'/$cell/seed$seed
  start=$(date +%s)
  if OMP_NUM_THREADS=1 bmbrl run "$recipe" method="$cell" scale=cpu20k seed="$seed" progress=false run_dir="$dir" \
      evaluation.episodes=3 "${extra[@]}" >> '"$OUT"'/logs/${cell}_seed$seed.log 2>&1; then
    echo "$(date +%H:%M:%S) done   $cell seed $seed in $(( $(date +%s) - start )) s"
  else
    echo "$(date +%H:%M:%S) FAILED $cell seed $seed (see '"$OUT"'/logs/${cell}_seed$seed.log)"
  fi' | tee -a "$OUT/study.log"
