#!/bin/bash
# Alternates the spinning bare timer and a default session, both 5 s at 10 kHz on the core a
# lone session gets, PAIRS times, so that the host's episodes of noise fall on both; prints
# each pair (timer misses, session misses, of which plant-late) and the pooled ratio.
# usage: timer-ab.sh PAIRS BIN_DIR   (BIN_DIR holds supervisor and plant-proc; docs/bench/first-exchange.md)
pairs=$1; bin=$2
dir=${AB_DIR:-/tmp/timer-ab}; mkdir -p "$dir"
timer=$dir/timer.toml
printf 'mode = "realtime"\nrate_hz = 10000.0\nduration_s = 5.0\n[realtime]\npacing = "spin"\ncores = "shared"\n' > "$timer"
t_sum=0; s_sum=0
for i in $(seq "$pairs"); do
  t=$("$bin/plant-proc" timer-baseline --config "$timer" | python3 -c 'import json,sys; print(json.load(sys.stdin)["deadline_misses"])')
  out=$dir/session-$(date +%s%N)
  "$bin/supervisor" run --mode realtime --rate-hz 10000 --duration-s 5 --out "$out" > "$out.log" 2>&1
  read -r s late < <(python3 -c 'import json,sys; s=json.load(open(sys.argv[1]+"/summary.json")); print(s["deadline_misses"], s["plant_late_cycles"])' "$out")
  echo "pair $i: timer $t, session $s (plant late $late) of 50000"
  t_sum=$((t_sum + t)); s_sum=$((s_sum + s))
done
python3 -c "import sys; t,s=int(sys.argv[1]),int(sys.argv[2]); print(f'pooled: timer {t}, session {s}, ratio', f'{s/t:.2f}' if t else ('inf' if s else '1.00'))" $t_sum $s_sum
