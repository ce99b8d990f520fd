#!/usr/bin/env bash
# Before spending device time on a queue: run each of its runs for a few generations here (on the CPU), exactly as
# the queue says but with --frames FRAMES, and print which ones start, train and finish. A run that would crash on
# the GPU crashes here first, at no device time.
#   tools/queue_smoke.sh QUEUE_FILE [FRAMES] [NAME_REGEX]
# FRAMES should exceed the preset's warm-up (10,000 frames for most) so that training runs too.
set -u
queue=$1; frames=${2:-20000}; pick=${3:-.}
dir=$(mktemp -d /tmp/queue_smoke.XXXX)
export XLA_FLAGS="${XLA_FLAGS:---xla_cpu_use_fusion_emitters=false}" PYTHONUNBUFFERED=1   # Meta-World on a CPU
fails=0
while read -r name flags; do
  [ -z "$name" ] && continue
  echo "$name" | grep -qE "$pick" || continue
  start=$(date +%s)
  if python3 -m jerl.cli train $flags --frames "$frames" --out "$dir/$name" --no-progress > "$dir/$name.log" 2>&1 \
      && [ -f "$dir/$name/final.json" ]; then
    echo "ok   $name ($(( $(date +%s) - start )) s)"
  else
    echo "FAIL $name ($(( $(date +%s) - start )) s): see $dir/$name.log"; tail -5 "$dir/$name.log"; fails=$((fails + 1))
  fi
done < "$queue"
exit $fails
