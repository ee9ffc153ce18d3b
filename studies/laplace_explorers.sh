#!/usr/bin/env bash
# Laplace explorers at the quickstart's size (issue 43, item 5): the quickstart's exploration
# (LapMCEnt with its three departures, 2000 real steps of the 19-D HalfCheetah) with one
# candidate change each, against the no-utility control (the same run with the utility scaled
# to ~0, where SAC maximises its entropy bonus alone) and Random, seeds 0-2. Exploration only:
# the cells and the health figures are in each run dir's exploration_metrics.csv, which
#   python studies/laplace_explorers.py runs/laplace_explorers --out docs/results/evidence4/laplace_explorers.csv
# tables. Resumable: re-running the command completes what is missing (a finished run dir is
# skipped by `bmbrl explore` itself; an interrupted one resumes from its transition log).
#   bash studies/laplace_explorers.sh                        # JOBS=2 at a time, one thread each
#   SEEDS="0" VARIANTS="control mi" bash studies/laplace_explorers.sh
set -uo pipefail
OUT=${OUT:-runs/laplace_explorers}
JOBS=${JOBS:-2}
SEEDS=${SEEDS:-"0 1 2"}
VARIANTS=${VARIANTS:-"control mi mi_sharp linearized saliency validation noise1 Random"}
mkdir -p "$OUT/logs"
for seed in $SEEDS; do for variant in $VARIANTS; do echo "$variant $seed"; done; done | xargs -P "$JOBS" -L 1 bash -c '
  variant=$0; seed=$1; recipe=quickstart
  case $variant in
    control) extra=("exploration.utility.squash_scale=1e-6") ;;
    quickstart) extra=() ;;
    mi) extra=("exploration.utility.name=mutual_information") ;;
    # BALD is about 10x smaller than the entropy in nats: a squash 10x sharper gives it the same spread.
    mi_sharp) extra=("exploration.utility.name=mutual_information" "exploration.utility.squash_temperature=1") ;;
    linearized) extra=("exploration.model.predictive=linearized") ;;
    saliency) extra=("exploration.model.subnet_selection=saliency") ;;
    validation) extra=("exploration.model.prior_precision=validation") ;;
    noise1) extra=("exploration.model.noise_multiplier=1.0") ;;
    Random) extra=("exploration.mode=random") ;;
    *) echo "unknown variant $variant"; exit 1 ;;
  esac
  dir='"$OUT"'/$variant/seed$seed
  start=$(date +%s)
  if OMP_NUM_THREADS=1 bmbrl explore "$recipe" method="$variant" seed="$seed" progress=false logger=none run_dir="$dir" \
      "${extra[@]}" >> '"$OUT"'/logs/${variant}_seed$seed.log 2>&1; then
    echo "$(date +%H:%M:%S) done   $variant seed $seed in $(( $(date +%s) - start )) s"
  else
    echo "$(date +%H:%M:%S) FAILED $variant seed $seed (see '"$OUT"'/logs/${variant}_seed$seed.log)"
  fi' | tee -a "$OUT/study.log"
