#!/usr/bin/env bash
# kill -9 of the relay under load, then a restart on the same port: every acknowledged op must be in
# the database afterwards. Usage: app/scripts/relay-kill9.sh [RUNS] [SESSIONS] [SECONDS]
# Needs a release build (cargo build --release -p hairbrush). Prints one line per run and a summary;
# exits non-zero if any run lost an acknowledged op.
set -u
RUNS=${1:-20}
SESSIONS=${2:-20}
SECONDS_=${3:-8}
BIN=${HAIRBRUSH:-target/release/hairbrush}
pass=0
for run in $(seq 1 "$RUNS"); do
  dir=$(mktemp -d)
  db=$dir/relay.sqlite
  port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
  "$BIN" serve --db "$db" --listen 127.0.0.1:$port --threads 1 > "$dir/serve1.log" 2>&1 &
  server=$!
  for _ in $(seq 100); do grep -q listening "$dir/serve1.log" 2>/dev/null && break; sleep 0.05; done
  "$BIN" loadtest --db "$db" --url ws://127.0.0.1:$port --sessions "$SESSIONS" --clients 8 --replicas 2 \
    --rate 10 --seconds "$SECONDS_" --seed "$run" --out "$dir/report.json" --json > /dev/null 2> "$dir/loadtest.log" &
  loadtest=$!
  for _ in $(seq 600); do grep -q "sending for" "$dir/loadtest.log" 2>/dev/null && break; sleep 0.05; done
  # Kill somewhere in the middle of the sending phase.
  sleep "$(python3 -c "import random; random.seed($run); print(round(random.uniform(1.0, $SECONDS_ - 2.0), 2))")"
  kill -9 "$server"
  wait "$server" 2>/dev/null
  sleep 0.3
  "$BIN" serve --db "$db" --listen 127.0.0.1:$port --threads 1 > "$dir/serve2.log" 2>&1 &
  server=$!
  wait "$loadtest"
  lt_rc=$?
  verify=$("$BIN" loadtest-verify --db "$db" --report "$dir/report.json" --json 2>&1)
  kill "$server" 2>/dev/null; wait "$server" 2>/dev/null
  summary=$(python3 - "$dir/report.json" "$verify" <<'PY'
import json, sys
try:
    r = json.load(open(sys.argv[1]))
except Exception as e:
    print("no-report", e); sys.exit(0)
v = json.loads(sys.argv[2].splitlines()[0]) if sys.argv[2].startswith("{") else {"lost": -1, "checked": 0}
print(v["lost"], v["checked"], r["sent"], r["acked"], r["reconnects"], len(r["errors"]))
PY
)
  read -r lost checked sent acked reconnects errors <<< "$summary"
  if [ "$lt_rc" = 0 ] && [ "$lost" = 0 ] && [ "$checked" -gt 0 ] && [ "$reconnects" -gt 0 ]; then
    pass=$((pass + 1)); verdict=ok
  else
    verdict=FAIL; echo "  logs kept in $dir"
  fi
  echo "run $run: $verdict  lost=$lost checked=$checked sent=$sent acked=$acked reconnects=$reconnects errors=$errors"
  [ "$verdict" = ok ] && rm -rf "$dir"
done
echo "$pass of $RUNS runs lost no acknowledged op"
[ "$pass" = "$RUNS" ]
