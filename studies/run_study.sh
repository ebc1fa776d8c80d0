# the study, one algorithm after the other (seed-major within each); resumable: rerun this script
set -u
while pgrep -f "equirotor study --recipes quick" > /dev/null; do sleep 10; done
Q="--recipes quick --quick-steps td3=100000,sac=100000,ppo=270000 --seeds 0-4 --out studies/grid --processes 2 --no-progress"
equirotor study $Q --algos td3 --continue-to paper --results studies/results_td3 >> studies/td3.log 2>&1
equirotor study $Q --algos ppo --results studies/results_ppo >> studies/ppo.log 2>&1
equirotor study $Q --algos sac --results studies/results_sac >> studies/sac.log 2>&1
