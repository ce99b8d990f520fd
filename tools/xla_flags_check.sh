#!/usr/bin/env bash
# Does recording loop bodies into CUDA graphs (XLA command buffers with WHILE/CONDITIONAL) speed jerl up on this
# GPU? Every jerl program there is launch-bound (a batched MJX Ant step costs about 1.4 ms at any batch; a learner
# update is hundreds of small kernels), so it might. Runs the harness's env-step and learner rows once per flag set
# and prints them side by side; the JSON (with XLA_FLAGS recorded) goes to $OUT (or /tmp).
# The flag set to use (the command buffers where they make the env step at least 10% faster and no learner row 10%
# slower, else the default) is written to $OUT/xla-flags-best.txt, so one command can measure and then go on:
#   tools/xla_flags_check.sh [SECONDS_PER_SET] [ALGOS...]
set -u
per=${1:-140}; shift || true
algos=${*:-td3 evorainbow}
out=${OUT:-/tmp}
sets=("" "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL")
for i in "${!sets[@]}"; do
  echo "== XLA_FLAGS='${sets[$i]}'"
  XLA_FLAGS="${sets[$i]}" timeout "$per" python3 benchmarks/throughput.py --env ant --batches 26 --update-seeds 3 \
    --algos $algos --no-runs --out "$out/xla-flags-$i.json" 2>&1 | grep -E "^(env|learner)"
done
python3 - "$out" "${#sets[@]}" <<'PY'
import json, os, sys
out, n = sys.argv[1], int(sys.argv[2])
rows = []
for i in range(n):
    path = os.path.join(out, f"xla-flags-{i}.json")
    if not os.path.exists(path):
        continue
    r = json.load(open(path))
    env = r.get("env_steps", [{}])[0].get("ms_per_batched_step", float("nan"))
    upd = {u["algo"]: u["updates_per_s_per_seed"] for u in r.get("updates", [])}
    rows.append((r["xla_flags"] or "(default)", env, upd, r["device"]))
print("| XLA_FLAGS | device | ms per Ant step (batch 26) | updates/s per seed (3 seeds) |\n|---|---|---|---|")
for flags, env, upd, dev in rows:
    print(f"| {flags} | {dev} | {env:.3f} | " + ", ".join(f"{k} {v:,.0f}" for k, v in upd.items()) + " |")
best = ""
if len(rows) == 2:
    (_, env0, upd0, _), (flags1, env1, upd1, _) = rows
    if env1 <= 0.9 * env0 and all(upd1.get(k, 0) >= 0.9 * v for k, v in upd0.items()):
        best = flags1
open(os.path.join(out, "xla-flags-best.txt"), "w").write(best)
print(f"best XLA_FLAGS: '{best}'")
PY
