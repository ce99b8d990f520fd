#!/usr/bin/env bash
# Works down a queue of `jerl train` runs on a GPU held for a limited time at a stretch: a batch queue's job time
# limit, or a lent machine's per-command limit. Run it once per slice; each slice goes on where the last stopped.
#   tools/device_slice.sh BUDGET_S QUEUE_FILE [JOBS]
#   RUNS=DIR (default runs): the run folders, kept between slices (on shared storage, or a checkout that stays)
#   PACK_DIR=DIR (default $OUT if set, else none; set and empty: none): where runs.tgz (every run folder without
#     checkpoints) goes
#   FRESH_MIN_S=S or "NAME=S ... [default=S]" (default 60): start a new run only with at least S seconds left,
#     the run's own S where its NAME is given (its expected wall time and a margin), so that one slice over a
#     queue of long and short runs starts the first that fits (a run whose folder has a
#     config.json is still resumed). A lent machine's checkpoints stay on it, so a run cut off by the end of a
#     session starts again next time: with S about one run's wall time, the later new runs are skipped and the
#     rest of the device time is left to shorter work
#   CHECKPOINT_EVERY=N (default: the run's own, the queue line's --checkpoint-every for a new run and the saved
#     setting on a resume): save every N chunks, 0 only when the run pauses or ends (a pause always saves). It
#     is a run setting, not part of what the run computes, and a resume saves it in config.json, so later
#     resumes keep it. On a lent machine the periodic saves guard nothing that outlives it and cost GPU time:
#     the replay buffers of 5 Ant Maze seeds took 1.0-3.4 s a save, 13% of session 29's TD3 run (53 saves at
#     --checkpoint-every 4)
#   TAIL=FILE: short work for the slice's time left after the queue, one job a line, "NAME SECONDS COMMAND...":
#     each runs (with bash -c, under a timeout of the time left) only if at least SECONDS are left, with
#     TAIL_OUT=RUNS/NAME made for what it writes, which is packed with the runs (no config.json there, so
#     tools/land_runs.py leaves it alone); its output goes to RUNS/NAME/log.txt and, prefixed, to this log. E.g.
#     "peer-evorl 330 python3 benchmarks/peer_evorl.py --frames 50000 --jerl --max-s 150 --out \$TAIL_OUT/peer.json"
#   SLICE_END_FILE=FILE: where a later look at the device time left can move the slice's end earlier (never later):
#     the file holds a time in seconds since the epoch, read before each run or tail job is started. A lent
#     machine's first call costs 67-172 s more than its command (its start and the transfers), which BUDGET_S
#     can only guess; tools/device_call.sh's `wait LEFT_S` writes the end the device time really leaves, so the
#     slice starts nothing that would outlast it
# QUEUE_FILE: one run per line, "NAME jerl-train-flags..." (e.g. "td3-ant --env ant --algo td3 --seeds 0 1 2").
# Each slice works down the queue: a run with RUNS/NAME/final.json is done; one with RUNS/NAME/config.json is
# resumed; otherwise started. Each gets the time left (minus a margin for packing) as --max-wall-s, so it pauses
# with a checkpoint instead of being killed. JOBS > 1 runs that many unfinished runs at once, as processes sharing
# the GPU (each gets 0.9 / JOBS of its memory). It does not pay: benchmarks/concurrency.py measured two 5-seed
# Trap Maze programs sharing an H100 at 0.73x the frames/s of one alone (docs/performance.md, 2026-12-22), so keep
# JOBS=1 and vmap more seeds instead. JAX's compilation cache lives in RUNS too, so the next slice
# starts without compiling. With a PACK_DIR, the run folders are packed into PACK_DIR/runs.tgz every minute and at
# the end, so a slice cut short still brings back the metrics written so far.
set -u
budget=$1; queue=$2; jobs=${3:-1}
fresh_spec=${FRESH_MIN_S:-60}
case $fresh_spec in *=*) ;; *) fresh_spec="default=$fresh_spec";; esac
for pair in $fresh_spec; do
  case $pair in
    [!=]*=[0-9]*) case ${pair#*=} in *[!0-9]*) bad=1;; *) bad=;; esac;;
    *) bad=1;;
  esac
  [ -n "$bad" ] && { echo "FRESH_MIN_S must be a whole number of seconds or NAME=SECONDS pairs (default=SECONDS" \
    "for the rest), got '$pair' in '${FRESH_MIN_S:-}'"; exit 2; }
done
fresh_min_for() {  # NAME: the seconds a new run of that name needs left
  local pair value=60
  for pair in $fresh_spec; do [ "${pair%%=*}" = default ] && value=${pair#*=}; done
  for pair in $fresh_spec; do [ "${pair%%=*}" = "$1" ] && value=${pair#*=}; done
  echo $value
}
tail_file=${TAIL-}
[ -z "$tail_file" ] || [ -f "$tail_file" ] || { echo "TAIL file '$tail_file' does not exist"; exit 2; }
if [ -n "$tail_file" ]; then
  while read -r name seconds cmd; do
    [ -z "$name" ] && continue
    case $seconds in ''|*[!0-9]*) echo "TAIL line '$name $seconds ...': SECONDS must be a whole number"; exit 2;; esac
    [ -n "$cmd" ] || { echo "TAIL line '$name $seconds': no COMMAND"; exit 2; }
  done < "$tail_file"
fi
ckpt_every=${CHECKPOINT_EVERY-}
case $ckpt_every in *[!0-9]*) echo "CHECKPOINT_EVERY must be a whole number of chunks (0: only at a pause or the end), got '$ckpt_every'"; exit 2;; esac
start=$(date +%s); margin=25
seconds_left() {  # until the slice's end, less the margin: BUDGET_S from the start, or SLICE_END_FILE's if sooner
  local end=$(( start + budget )) sooner
  if [ -n "${SLICE_END_FILE:-}" ] && [ -f "$SLICE_END_FILE" ] && read -r sooner < "$SLICE_END_FILE"; then
    case $sooner in ''|*[!0-9]*) ;; *) [ "$sooner" -lt "$end" ] && end=$sooner;; esac
  fi
  echo $(( end - $(date +%s) - margin ))
}
runs=${RUNS:-runs}; pack_dir=${PACK_DIR-${OUT:-}}
mkdir -p "$runs"; runs=$(cd "$runs" && pwd)
export JAX_COMPILATION_CACHE_DIR=$runs/jax-cache PYTHONUNBUFFERED=1
[ "$jobs" -gt 1 ] && export XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.9 / $jobs, 3))")
pack() {  # a complete archive or none: written aside, then renamed; one packer at a time
  [ -n "$pack_dir" ] || return 0
  flock /tmp/device_slice.pack.lock sh -c "tar -czf $pack_dir/.runs.tgz.part --exclude=checkpoints \
    --exclude=jax-cache -C $(dirname $runs) $(basename $runs) && mv $pack_dir/.runs.tgz.part $pack_dir/runs.tgz"
}
( while sleep 60; do pack; done ) >/dev/null 2>&1 &   # its own output: a pipe after this script ends with it
packer=$!
running() { jobs -rp | grep -vx "$packer" | wc -l; }   # runs in flight (the packer aside)
one() {  # NAME FLAGS...: start, resume or skip one run
  local name=$1; shift
  [ -f $runs/$name/final.json ] && { echo "== $name: done"; return; }
  local left=$(seconds_left)
  [ $left -lt 60 ] && { echo "== $name: no time left in this slice"; return; }
  local args need=$(fresh_min_for $name)
  if [ -f $runs/$name/config.json ]; then args="--resume $runs/$name"
  elif [ $left -lt $need ]; then echo "== $name: not started, ${left} s left < FRESH_MIN_S for it ($need s)"; return
  else args="$* --out $runs/$name"; fi
  [ -n "$ckpt_every" ] && args="$args --checkpoint-every $ckpt_every"   # after the queue's: the last flag wins
  echo "== $name: jerl train $args --max-wall-s $left"
  python3 -m jerl.cli train $args --no-progress --max-wall-s $left 2>&1 \
    | grep --line-buffered -vE "warn|Brax System|Failed to import|slow_operation|Constant folding|^$" \
    | sed -u "s/^/[$name] /"
}
while read -r name flags; do
  [ -z "$name" ] && continue
  [ -f $runs/$name/final.json ] && { echo "== $name: done"; continue; }
  one $name $flags < /dev/null &
  while [ "$(running)" -ge "$jobs" ]; do sleep 2; done
done < "$queue"
while [ "$(running)" -gt 0 ]; do sleep 2; done
if [ -n "$tail_file" ]; then
  while read -r name seconds cmd; do
    [ -z "$name" ] && continue
    left=$(seconds_left)
    if [ "$left" -lt "$seconds" ]; then echo "== tail $name: not started, ${left} s left < its ${seconds} s"; continue; fi
    mkdir -p "$runs/$name"
    echo "== tail $name: $cmd (timeout ${left} s)"
    TAIL_OUT=$runs/$name timeout "$left" bash -c "$cmd" < /dev/null 2>&1 | tee "$runs/$name/log.txt" \
      | grep --line-buffered -vE "warn|Brax System|Failed to import|slow_operation|Constant folding|^$" \
      | sed -u "s/^/[$name] /"
    echo "== tail $name: exit ${PIPESTATUS[0]}"
  done < "$tail_file"
fi
pkill -P $packer 2>/dev/null; kill $packer 2>/dev/null
[ -z "$pack_dir" ] || { pack && echo "packed $(du -h $pack_dir/runs.tgz | cut -f1)"; }
