#!/bin/bash
# One default 5 s per-joint 10 kHz session of SUPERVISOR, summarised in a line:
# TAG misses plant-late-cycles rtt-p50 rtt-p99 rtt-p99.9 (us) context-switches-per-cycle.
# usage: ab-session.sh TAG SUPERVISOR (docs/bench/batch-ab.md)
tag=$1; sv=$2
mkdir -p "${AB_DIR:-/tmp/ab}"
out=${AB_DIR:-/tmp/ab}/$tag-$(date +%s%N)
# The core auto places a lone session on: the highest one.
core=${AB_CORE:-$(( $(nproc) - 1 ))}
$sv run --mode realtime --rate-hz 10000 --duration-s 5 --out $out > $out.log 2>&1 &
pid=$!
sleep 1.5
cs=$(perf stat -x, -e context-switches -C $core -- sleep 2 2>&1 | grep context | cut -d, -f1)
wait $pid
python3 - "$out" "$tag" "$cs" <<'PY'
import json,sys,csv
s=json.load(open(sys.argv[1]+"/summary.json"))
rt=s["latency_ns"]["round_trip"]
late=sum(1 for r in csv.DictReader(open(sys.argv[1]+"/timing.csv")) if r["plant_late"]=="1")
print(f'{sys.argv[2]} {s["deadline_misses"]} {late} {rt["p50"]/1e3:.1f} {rt["p99"]/1e3:.1f} {rt["p99_9"]/1e3:.1f} {int(sys.argv[3])/20000:.2f}')
PY
