#!/usr/bin/env bash
# Side-by-side A/B of two builds of the team_pace example (see benches/README.md):
#   [CALLS=10] benches/ab_team_pace.sh BASE_BINARY NEW_BINARY [busy]
# alternates the two binaries for 3 rounds of CALLS calls each (default 10); with "busy", a Python
# busy loop pinned to CPU 0 runs meanwhile (killed by its pid on exit).
set -euo pipefail
base=$1 new=$2
if [ "${3:-}" = busy ]; then
  python3 -c 'import os
os.sched_setaffinity(0, {0})
while True: pass' &
  busy=$!
  trap 'kill $busy' EXIT
  echo "busy loop (pid $busy) on CPU 0"
fi
uptime
for round in 1 2 3; do
  echo "round $round, base:"; "$base" ${CALLS:-10}
  echo "round $round, new:"; "$new" ${CALLS:-10}
done
