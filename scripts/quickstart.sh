#!/usr/bin/env bash
# The quick pipeline, on the built-in defaults (README "The two commands"):
#   1. scripted-expert demonstrations of all four embodiments (1-3 debris, 64 px);
#   2. the learned reward: the built-in encoder that never saw the gripper, checked on the new
#      gripper 3-debris demos (or, with PRETRAIN_STEPS=N, a small encoder pretrained here for N
#      steps on the other three embodiments' 1-2 debris demos);
#   3. SAC (TorchRL) on the gripper with 3 debris and the VIRL reward, a short budget, next to a
#      random policy: a results table and a plot of eval score against environment steps.
# Output goes to ${OUT:-out/quickstart}. Knobs: SAC_STEPS (default 10000), SEED (0), PRETRAIN_STEPS.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-out/quickstart}"
SAC_STEPS="${SAC_STEPS:-10000}"
SEED="${SEED:-0}"
PRETRAIN_STEPS="${PRETRAIN_STEPS:-0}"
EMBODIMENT=gripper
mkdir -p "$OUT"

echo "== build (release)"
cargo build --release --locked -p virl-envs --examples
cargo build --release --locked -p virl --bin virl
VIRL=./target/release/virl

# named by what it holds: re-running resumes it, another seed makes another one
DEMOS="$OUT/demos-64px-seed$SEED"
echo "== 1. demonstrations (XIRL layout) in $DEMOS"
$VIRL demos --embodiment gripper,shortstick,mediumstick,longstick --debris 1,2,3 \
    --variant demo --episodes 10 --valid-fraction 0.2 --size 64 --seed "$SEED" --out "$DEMOS"
./target/release/examples/episode_gif --out "$OUT/gifs" --debris 3 --size 192 --policy expert --seed 7 > /dev/null

ENCODER="builtin:$EMBODIMENT"
if [ "$PRETRAIN_STEPS" -gt 0 ]; then
    echo "== 2. pretrain a small encoder for $PRETRAIN_STEPS steps (holding out the $EMBODIMENT)"
    $VIRL pretrain --data "$DEMOS" --holdout "$EMBODIMENT" --debris 1,2 --preset small \
        --steps "$PRETRAIN_STEPS" --out "$OUT/encoder-$PRETRAIN_STEPS"
    ENCODER="$OUT/encoder-$PRETRAIN_STEPS"
fi
echo "== 2. the learned reward ($ENCODER) on the held-out $EMBODIMENT's 3-debris demos"
$VIRL eval-reward --encoder "$ENCODER" --data "$DEMOS" --embodiments "$EMBODIMENT" --debris 3 \
    --partial-progress 10 --rollout-embodiment "$EMBODIMENT" --rollout-debris 3 > "$OUT/reward_eval.json"
python3 -c "
import json; d = json.load(open('$OUT/reward_eval.json'))
print(f\"   {d['videos']} videos: Spearman(reward, time) {d['spearman_reward_time']:.3f}, \"
      f\"last frame above first {d['last_above_first']:.0%}, alignment Kendall tau {d['kendall_tau']:.3f}, \"
      f\"{d['reward_frames_per_s']:.0f} frames/s\")
p = d['partial_progress']
print(f\"   expert stopped after k = 0..3 debris: Kendall tau(k, reward) {p['kendall_tau']:.3f}, \"
      f\"mean reward per k {[round(r, 3) if r is not None else None for r in p['mean_reward_per_k']]}\")"

# shellcheck source=scripts/python_env.sh
source scripts/python_env.sh
build_wheel

echo "== 3. SAC with the VIRL reward: $EMBODIMENT, 3 debris, $SAC_STEPS env steps (seed $SEED)"
rm -rf "$OUT/sac-virl"
"$VENV/bin/python" examples/sac/train_sac.py --preset cpu --env-id VIRL-SweepToGoal-3debris \
    --embodiment "$EMBODIMENT" --reward virl --encoder "$ENCODER" --seed "$SEED" \
    --total-steps "$SAC_STEPS" --eval-every $((SAC_STEPS / 4)) --out "$OUT/sac-virl"
"$VENV/bin/python" examples/sac/random_baseline.py --env-id VIRL-SweepToGoal-3debris \
    --embodiment "$EMBODIMENT" --episodes 50 --seed "$SEED" --out "$OUT/random.json" > /dev/null
"$VENV/bin/python" examples/sac/plot_runs.py --run "SAC + VIRL reward=$OUT/sac-virl" \
    --random "$OUT/random.json" --out "$OUT/eval_score.png" \
    --title "SAC, $EMBODIMENT, 3 debris, reward from $ENCODER"
echo "done: $OUT/eval_score.png, $OUT/sac-virl/metrics.csv, $OUT/gifs/*.gif"
