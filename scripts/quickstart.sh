#!/usr/bin/env bash
# The main job as it stands: build in release, write a small demonstration dataset, show every
# embodiment's scripted expert sweeping debris (GIFs + contact sheets), and print the measured
# environment throughput and expert success rates as JSON lines. Output goes to
# ${OUT:-out/quickstart}; re-running resumes the dataset.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-out/quickstart}"
mkdir -p "$OUT"

cargo build --release --locked -p virl-envs --examples
cargo build --release --locked -p virl --bin virl

echo "== a small cross-embodiment demonstration dataset (XIRL layout) in $OUT/demos"
./target/release/virl demos --embodiment gripper,shortstick,mediumstick,longstick --debris 1,2,3 \
    --variant demo --episodes 5 --valid-fraction 0.2 --size 112 --seed 0 --out "$OUT/demos"

echo "== expert demonstrations, 3 debris (GIFs and contact sheets in $OUT)"
./target/release/examples/episode_gif --out "$OUT" --debris 3 --size 192 --policy expert --seed 7

echo "== environment throughput (steps/s, one core; gripper, 3 debris)"
for render in none 112; do
    ./target/release/examples/throughput --embodiment gripper --debris 3 --render "$render" --steps 20000 --envs 1
done

echo "== expert success over 50 randomised layouts per case"
./target/release/examples/expert_success --episodes 50 --debris 1,2,3
echo "done: look at $OUT/*.gif"
