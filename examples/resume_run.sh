#!/usr/bin/env bash
# Start a run, interrupt it, resume it: the resumed run ends exactly where an uninterrupted one would.
set -euo pipefail
morse train cartpole-mo --method morse --steps 200000 --seed 3 --out runs/resume-demo &
pid=$!
sleep 20 && kill -INT "$pid" || true
wait "$pid" || true
morse train --resume runs/resume-demo
cat runs/resume-demo/summary.json
