#!/usr/bin/env bash
# After experiments/scripts/realistic_set.sh (its verdict in runs/sets-val/one-set-or-two.md):
# fit the two sets in the size budget, then the runs on test of issues 42 and 43, once each.
# Every step resumes where it stopped: after an interruption, run the same command again.
#
#   (nohup bash experiments/scripts/realistic_test.sh >> runs/realistic-test.log 2>&1 &)
#
# 1. leave out of each set the fine-tunes its val selection serves nowhere, decided again from
#    the val runs it was decided on (nothing is evaluated again);
# 2. Tables 1 and 2 and the bars under realistic sensing, and under realistic sensing + drift,
#    on the 50 test buildings (1,000 episodes a row), into bench/targets-realistic{,-drift}/test;
# 3. `compare answer` under ideal and realistic sensing, shipped into bench/answer/{ideal,realistic};
# 4. make results (docs/results.md and the README's blocks from bench/).
set -euo pipefail
cd "$(dirname "$0")/../.."
compare=.venv/bin/compare
step() { echo "== $(date -u +%FT%TZ) $*"; }
runs_of() { .venv/bin/python -c "import json, sys; print(' '.join(json.load(open(sys.argv[1]))['runs']))" "$1"; }

if ! grep -q "two sets" runs/sets-val/one-set-or-two.md; then
    echo "runs/sets-val/one-set-or-two.md does not say two sets: one set serving both modes needs a" \
         "selection per mode, which is not built" >&2
    exit 2
fi

step "1/4 leave out what each set serves nowhere"
if ! grep -q '"left_out"' checkpoints/selection.json; then
    # shellcheck disable=SC2046
    $compare select --runs $(runs_of checkpoints/selection.json) --leave-out-unserved
fi
if ! grep -q '"left_out"' checkpoints/realistic/selection.json; then
    # shellcheck disable=SC2046
    $compare select --runs $(runs_of checkpoints/realistic/selection.json) --checkpoints checkpoints/realistic \
        --leave-out-unserved
fi

step "2/4 the paper's tables and the bars on test, realistic sensing (lattice, then drift)"
for mode in realistic realistic-drift; do
    act=lattice; [[ $mode == realistic-drift ]] && act=drift
    $compare targets --split test --sensing realistic --actuation $act --out runs/targets-$mode/test --resume
    mkdir -p bench/targets-$mode/test
    cp runs/targets-$mode/test/targets.json runs/targets-$mode/test/targets.md bench/targets-$mode/test/
done

step "3/4 where learning wins, ideal and realistic sensing, on test"
$compare answer --out runs/answer/ideal --ship bench/answer/ideal
$compare answer --out runs/answer/realistic --sensing realistic --ship bench/answer/realistic

step "4/4 the documents"
make results
step "done"
