#!/usr/bin/env bash
# Task I (extrapolation) for every method, one held-out embodiment and one demo setting:
# pretrain each method (small preset, 300 steps, seed 0) on the other three embodiments' videos of
# DEBRIS debris, then evaluate it on the held-out embodiment's 3-debris videos and in the simulator
# (20 partial-progress layouts, 10 random rollouts). Resumable: finished encoders are kept.
#
#   bash examples/methods/task1.sh DATA OUT HOLDOUT DEBRIS     (e.g. data/demos runs/task1 gripper 2)
#   python examples/methods/table.py OUT                        (the Markdown table)
#
# DATA is `virl demos --size 64 --episodes 50 --seed 0 --out DATA`. Two jobs at a time, one thread each.
set -euo pipefail
DATA=$1 OUT=$2 HOLDOUT=$3 DEBRIS=$4
VIRL=${VIRL:-target/release/virl}
dir="$OUT/$HOLDOUT-$DEBRIS"
mkdir -p "$dir"
run() {
    local m=$1
    [ -f "$dir/$m/reward.json" ] || RAYON_NUM_THREADS=1 "$VIRL" pretrain --data "$DATA" --holdout "$HOLDOUT" \
        --debris "$DEBRIS" --method "$m" --preset small --steps 300 --eval-every 100 --out "$dir/$m" \
        > "$dir/$m.train.json" 2> "$dir/$m.train.err"
    RAYON_NUM_THREADS=1 "$VIRL" eval-reward --encoder "$dir/$m" --data "$DATA" --embodiments "$HOLDOUT" --debris 3 \
        --partial-progress 20 --random-rollouts 10 --rollout-embodiment "$HOLDOUT" --rollout-debris 3 \
        > "$dir/$m.eval.json" 2> "$dir/$m.eval.err"
    echo "$HOLDOUT $DEBRIS->3 $m done"
}
run virl & run xirl & wait
run tcn & run lifs & wait
run graphirl & run graphirl-any & wait
run virl-no-agent
