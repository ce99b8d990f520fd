#!/usr/bin/env bash
# Does recording loop bodies into CUDA graphs (XLA command buffers with WHILE/CONDITIONAL) speed jerl up on this
# GPU? Every jerl program there is launch-bound (a batched MJX Ant step costs about 1.4 ms at any batch; a learner
# update is hundreds of small kernels), so it might. Runs the harness's env-step and learner rows once per flag set
# and prints them side by side; the JSON (with XLA_FLAGS recorded) goes to $OUT (or /tmp).
# The flag set to use is written to $OUT/xla-flags-best.txt, so one command can measure and then go on: the set
# whose rows are on geometric mean at least 10% faster than the default's, with no row 10% slower (else the
# default, an empty line).
#   tools/xla_flags_check.sh [SECONDS_PER_SET] [ALGOS...]
#   XLA_SETS='FLAGS A|FLAGS B' tools/xla_flags_check.sh ...   these flag sets instead of the command buffers, each
#                                                             beside the default (e.g. XLA's GEMM fusions)
# A set this jaxlib does not accept is skipped (a few seconds), and a run that fails or times out prints its
# log's end ($OUT/xla-flags-N.log keeps it all).
set -u
per=${1:-140}; shift || true
algos=${*:-td3 evorainbow}
out=${OUT:-/tmp}
sets=("")
IFS='|' read -r -a extra <<< "${XLA_SETS:---xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL}"
sets+=("${extra[@]}")
for i in "${!sets[@]}"; do
  echo "== XLA_FLAGS='${sets[$i]}'"
  # a set that fails or times out must not be scored, or read, from an earlier call's files
  rm -f "$out/xla-flags-$i.json" "$out/xla-flags-$i.log"
  # XLA aborts the process on a flag its build does not know, so a misspelt set costs seconds here, not its slot
  err=$(XLA_FLAGS="${sets[$i]}" timeout 120 python3 -c \
    "import jax, jax.numpy as jnp; jax.jit(lambda x: x @ x)(jnp.ones((8, 8))).block_until_ready()" 2>&1)
  rc=$?
  if [ $rc -ne 0 ]; then
    if echo "$err" | grep -q "Unknown flag"; then echo "skipped: this jaxlib does not know a flag of the set:"
    else echo "skipped: a tiny program under these flags failed (exit $rc):"; fi
    echo "$err" | grep -vE "^\s*$" | tail -3; continue
  fi
  XLA_FLAGS="${sets[$i]}" timeout "$per" python3 benchmarks/throughput.py --env ant --batches 26 --update-seeds 3 \
    --algos $algos --no-runs --out "$out/xla-flags-$i.json" > "$out/xla-flags-$i.log" 2>&1
  rc=$?
  grep -E "^(env|learner)" "$out/xla-flags-$i.log"
  [ $rc -eq 0 ] || { echo "exit $rc$([ $rc -eq 124 ] && echo ": over ${per} s"); the log's end:"; tail -3 "$out/xla-flags-$i.log"; }
done
python3 - "$out" "${#sets[@]}" <<'PY'
import json, math, os, sys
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
best, best_gain = "", 1.1
if rows and rows[0][0] == "(default)":
    _, env0, upd0, _ = rows[0]
    for flags, env, upd, _ in rows[1:]:
        # speed-ups over the default: the env step's time ratio and each learner's rate ratio
        gains = [env0 / env] + [upd.get(k, 0.0) / v for k, v in upd0.items()]
        gain = math.prod(gains) ** (1 / len(gains))
        if min(gains) >= 0.9 and gain >= best_gain:
            best, best_gain = flags, gain
open(os.path.join(out, "xla-flags-best.txt"), "w").write(best)
print(f"best XLA_FLAGS: '{best}'")
PY
