#!/usr/bin/env bash
# Starts benchmarks/peer_rl.py for several learners at once on one GPU, one process each (every run is
# launch-bound, so they share the card at little cost), and returns at once; each writes DIR/NAME.json (its curve,
# rewritten as it grows) and DIR/NAME.log. Wait for them with `wait_peer_rl DIR`-style polling of DIR/*.json's
# "complete", or just `ls DIR`. Each process gets a slice of the GPU's memory instead of JAX's default 75%.
#   tools/peer_rl.sh DIR [LEARNER...]     (default: brax-sac rejax-td3 jerl-td3-8 jerl-sac-8 jerl-td3)
#   EXTRA="--frames 200000" tools/peer_rl.sh DIR ...   extra arguments for every learner
set -u
dir=${1:?usage: tools/peer_rl.sh DIR [LEARNER...]}; shift
learners=${*:-brax-sac rejax-td3 jerl-td3-8 jerl-sac-8 jerl-td3}
mkdir -p "$dir"
n=$(echo $learners | wc -w)
frac=$(python3 -c "print(min(0.75, 0.9 / $n))")
for l in $learners; do
  XLA_PYTHON_CLIENT_MEM_FRACTION=$frac setsid nohup python3 benchmarks/peer_rl.py --learner "$l" \
    --out "$dir/$l.json" ${EXTRA:-} > "$dir/$l.log" 2>&1 < /dev/null &
  echo "started $l (pid $!, memory fraction $frac): $dir/$l.log"
done
