#!/usr/bin/env bash
# The study of issue 24, one algorithm after the other (seed-major within each, then its continued
# cells), each writing interim results into studies/results_<algo>/. Resumable: it trains only what is
# missing, so run it again after an interruption (studies/README.md).
set -u
cd "$(dirname "$0")/.."
Q="--recipes quick --quick-steps td3=100000,sac=100000,ppo=270000 --seeds 0-4 --out studies/grid --processes 2 --no-progress --continue-to paper"
for a in td3 sac ppo; do
  equirotor study $Q --algos $a --results studies/results_$a >> studies/$a.log 2>&1
done
equirotor study $Q --no-train --results docs/results >> studies/final.log 2>&1
