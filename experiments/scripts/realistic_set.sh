#!/usr/bin/env bash
# Issue 42's realistic set, from training to the one-set-or-two verdict, on val only (nothing
# here reads test). Every step resumes where it stopped: after an interruption, run the same
# command again. The test runs come after the verdict, by hand (docs/notes/
# 2026-12-21-realistic-sensing.md, "Next").
#
#   (nohup bash experiments/scripts/realistic_set.sh >> runs/realistic-set.log 2>&1 &)
#
# 1. train what is unfinished (the cpu preset, realistic views, drift rollouts) and ship the set
#    into checkpoints/realistic as float16, as the ideal set ships;
# 2. decide on val which candidate each setting serves, and ours' start-view calibration;
# 3. run the realistic set under ideal sensing on the val rows the ideal set ran
#    (runs/sets-val/ideal), and compare them row by row: one set if it loses at most 2 points
#    on every row, else two.
set -euo pipefail
cd "$(dirname "$0")/../.."
compare=.venv/bin/compare
step() { echo "== $(date -u +%FT%TZ) $*"; }

step "1/3 train and ship the realistic set"
if [[ -n "${FIRST:-}" ]]; then  # FIRST=A,B: train these first (ours' all-from-path for an early look)
    $compare checkpoints --preset cpu --sensing realistic --actuation drift --jobs 2 --unfinished \
        --workdir runs/train-realistic --weights-dtype float16 --models "$FIRST"
fi
$compare checkpoints --preset cpu --sensing realistic --actuation drift --jobs 2 --unfinished \
    --workdir runs/train-realistic --weights-dtype float16

step "2/3 select on val under realistic sensing and drift"
$compare select --sensing realistic --actuation drift --workdir runs/select-realistic --workers 2

step "3/3 the realistic set under ideal sensing, against the ideal set"
$compare targets --split val --episodes 200 --parts path-following,full-system --workers 2 \
    --checkpoints checkpoints/realistic --out runs/sets-val/realistic --resume
.venv/bin/python experiments/scripts/one_set_or_two.py runs/sets-val/ideal runs/sets-val/realistic \
    | tee runs/sets-val/one-set-or-two.md
step "done"
