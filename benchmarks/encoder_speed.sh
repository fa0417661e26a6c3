#!/usr/bin/env bash
# candle (virl/examples/encoder_speed.rs) against torch eager (benchmarks/encoder_speed_torch.py):
# one JSON line per run, to stdout. The torch run must have the candle model's parameter count.
#
#   benchmarks/encoder_speed.sh                      # small and paper, 1 and 2 threads, 5 iterations
#   PRESETS=small THREADS=1 ITERS=3 benchmarks/encoder_speed.sh
#   EXTRA="--frames-per-video 4" PRESETS=paper benchmarks/encoder_speed.sh   # a smaller paper batch
#
# The full `paper` training batch (4 x 40 frames, 800 node images at 112 px) needed about 20 GB
# of memory in candle before its fused convolution ops (4 x 4 frames: 4.7 GB then, 2.5 GB now);
# see virl/README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
PRESETS=${PRESETS:-"small paper"}
THREADS=${THREADS:-"1 2"}
ITERS=${ITERS:-5}
EXTRA=${EXTRA:-}
cargo build --release -q -p virl --example encoder_speed
bin=${CARGO_TARGET_DIR:-target}/release/examples/encoder_speed
echo "# $(uptime)" >&2
cfg=$(mktemp)
trap 'rm -f "$cfg"' EXIT
for preset in $PRESETS; do
  "$bin" --preset "$preset" --print-config > "$cfg"
  for n in $THREADS; do
    # shellcheck disable=SC2086
    candle=$(RAYON_NUM_THREADS=$n "$bin" --preset "$preset" --iters "$ITERS" $EXTRA)
    echo "$candle"
    params=$(echo "$candle" | "$PYTHON" -c 'import json, sys; print(json.load(sys.stdin)["params"])')
    # shellcheck disable=SC2086
    "$PYTHON" benchmarks/encoder_speed_torch.py --config "$cfg" --preset "$preset" --iters "$ITERS" --threads "$n" \
      --expect-params "$params" $EXTRA
  done
done
echo "# $(uptime)" >&2
