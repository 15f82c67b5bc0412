#!/bin/bash
# Measures the Zenoh link on one machine, two iceoryx2 domains as two hosts (README, "Across
# hosts"): a watcher over the link at 1 and 10 kHz, the same session with the link on and off
# side by side, and one joint's controller on "host B" at 100, 500 and 1000 Hz beside the same
# session all local. Writes link.md (tables) and the run directories into OUT.
#
#   docs/bench/link.sh [OUT]          # after cargo build --release; about 3 minutes
set -euo pipefail
S=${S:-./target/release/supervisor}
OUT=${1:-runs/link-bench-$(date -u +%Y%m%dT%H%M%SZ)}
A=examples/link/hosta.json5
B=examples/link/hostb.json5
ROUNDS=${ROUNDS:-3}
mkdir -p "$OUT"
md="$OUT/link.md"
# Both "hosts" hold the link's secret (a session with a remote joint needs one).
secret="$OUT/link.secret"
(umask 077 && head -c 32 /dev/urandom | base64 > "$secret")
j() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(eval(sys.argv[2]))" "$@"; }

# The session id of a run that writes its live session file in the user's folder
# (shared_types::user_files).
users_folder=${XDG_RUNTIME_DIR:+$XDG_RUNTIME_DIR/nafc_stack}
users_folder=${users_folder:-/tmp/nafc_stack-$(id -u)}
session_in() {
  local domain=$1 i
  for i in $(seq 1 300); do
    local f
    f=$(ls "$users_folder"/sessions/"$domain"/ 2>/dev/null | head -1 || true)
    if [ -n "$f" ]; then echo "${f%.toml}"; return; fi
    sleep 0.02
  done
  echo "no session in domain $domain" >&2; exit 1
}

{
  echo "# Zenoh link on one machine ($(date -u +%F), $(nproc) cores)"
  echo
  echo "Two iceoryx2 domains, Zenoh 1.9 over tcp/127.0.0.1, multicast off (examples/link). Latency: plant publish to arrival, CLOCK_REALTIME on both sides."
  echo
  echo "## A watcher on host B"
  echo
  echo "| round | rate (Hz) | received | lost | received % | p50 (us) | p90 | p99 | max | session misses % |"
  echo "|---|---|---|---|---|---|---|---|---|---|"
} > "$md"
for r in $(seq 1 "$ROUNDS"); do
  for rate in 1000 10000; do
    d="$OUT/watch-$rate-$r"
    $S run --mode realtime --rate-hz $rate --duration-s 6 --domain hosta --link zenoh=$A --out "$d" >/dev/null 2>&1 &
    pid=$!
    sid=$(session_in hosta)
    $S watch "$sid" --domain hostb --link zenoh=$B --seconds 4 --json > "$d.watch.json"
    wait $pid
    rec=$(j "$d.watch.json" "d['samples_received']")
    lost=$(j "$d.watch.json" "d['samples_lost']")
    lat=$(j "$d.watch.json" "' | '.join('%.1f' % (d['latency_ns'][k]/1e3) for k in ['p50','p90','p99','max'])")
    miss=$(j "$d/summary.json" "'%.3f' % (100*d['deadline_misses']/d['cycles'])")
    pct=$(python3 -c "print('%.3f' % (100*$rec/($rec+$lost)))")
    echo "| $r | $rate | $rec | $lost | $pct | $lat | $miss |" >> "$md"
  done
done

{
  echo
  echo "## Host A's loop with the link on and off, side by side"
  echo
  echo "| round | rate (Hz) | link | misses % | RTT p50 (us) | RTT p99 | compute p50 (ns) | wake p99 (us) |"
  echo "|---|---|---|---|---|---|---|---|"
} >> "$md"
for r in $(seq 1 "$ROUNDS"); do
  for rate in 1000 10000; do
    for link in off on; do
      d="$OUT/ab-$rate-$link-$r"
      flags=()
      [ $link = on ] && flags=(--link zenoh=$A)
      $S run --mode realtime --rate-hz $rate --duration-s 5 "${flags[@]}" --out "$d" --json >/dev/null 2>&1
      row=$(j "$d/summary.json" "'%.3f | %.1f | %.1f | %d | %.1f' % (100*d['deadline_misses']/d['cycles'], d['latency_ns']['round_trip']['p50']/1e3, d['latency_ns']['round_trip']['p99']/1e3, d['latency_ns']['controller_compute']['p50'], d['latency_ns']['wake_jitter']['p99']/1e3)")
      echo "| $r | $rate | $link | $row |" >> "$md"
    done
  done
done

{
  echo
  echo "## Joint 2's controller on host B, beside the same session all local"
  echo
  echo "| round | rate (Hz) | joint 2 | misses % | joint 2 misses | RTT p50 (us) | RTT p99 | link p50 to B (us) | max abs(e2) rad | watchdog trips |"
  echo "|---|---|---|---|---|---|---|---|---|---|"
} >> "$md"
for r in $(seq 1 "$ROUNDS"); do
  for rate in 100 500 1000; do
    for where in local remote; do
      d="$OUT/remote-$rate-$where-$r"
      if [ $where = local ]; then
        $S run --mode realtime --rate-hz $rate --duration-s 5 --out "$d" --json >/dev/null 2>&1
        lat="-"
      else
        $S run --mode realtime --rate-hz $rate --duration-s 5 --domain hosta --link zenoh=$A --remote-joint 2 --link-secret "$secret" --out "$d" --json >/dev/null 2>&1 &
        pid=$!
        sid=$(session_in hosta)
        $S join "$sid" --joint 2 --domain hostb --link zenoh=$B --link-secret "$secret" --out "$d-join" --json > "$d.join.json"
        wait $pid
        lat=$(j "$d.join.json" "'%.1f' % (d['latency_ns']['p50']/1e3)")
      fi
      row=$(j "$d/summary.json" "'%.3f | %d | %.1f | %.1f' % (100*d['deadline_misses']/d['cycles'], d['joints'][1]['deadline_misses'], d['latency_ns']['round_trip']['p50']/1e3, d['latency_ns']['round_trip']['p99']/1e3)")
      e2=$(j "$d/summary.json" "'%.3e' % d['joints'][1]['max_abs_error_rad']")
      trips=$(j "$d/summary.json" "sum(1 for f in d['faults'] if f.get('event') == 'watchdog')")
      echo "| $r | $rate | $where | $row | $lat | $e2 | $trips |" >> "$md"
    done
  done
done
cat "$md"
