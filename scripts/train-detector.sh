#!/usr/bin/env bash
# Reproduce a detector end to end: render the training and held-out sets, train, evaluate.
#   bash scripts/train-detector.sh            # light (the shipped model; ~5 h on a 2-core CPU)
#   bash scripts/train-detector.sh paper      # the paper's ResNet50-FPN (needs a GPU: 30k iterations)
# Several GPUs: TORCHRUN_GPUS=4 bash scripts/train-detector.sh paper
# Everything goes under ${WORK:-work/detector}/; nothing is downloaded (ImageNet weights come
# from a wheel for light; paper trains from scratch unless its config names a local file).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/setup.sh"
cd "$ROOT"
CONFIG="${1:-light}"
WORK="${WORK:-work/detector}"
mkdir -p "$WORK"
[ -f "$WORK/train-a/annotations.json" ] || harvest synth --out "$WORK/train-a" --frames 450 --seed 1000
[ -f "$WORK/train-b/annotations.json" ] || harvest synth --out "$WORK/train-b" --frames 450 --seed 1001
[ "$CONFIG" != light ] || [ -f "$WORK/train-c/annotations.json" ] || harvest synth --out "$WORK/train-c" --frames 450 --seed 1002
[ "$CONFIG" != light ] || [ -f "$WORK/train-d/annotations.json" ] || \
  harvest synth --out "$WORK/train-d" --frames 450 --seed 1003 --distractor-share 0.5
[ "$CONFIG" != light ] || [ -f "$WORK/train-e/annotations.json" ] || \
  harvest synth --out "$WORK/train-e" --frames 450 --seed 1004 --distractor-share 0.3
[ -f "$WORK/test/annotations.json" ] || harvest synth --out "$WORK/test" --frames 100 --seed 5000
if [ -n "${TORCHRUN_GPUS:-}" ]; then
  torchrun --nproc-per-node="$TORCHRUN_GPUS" -m harvest.cli train "$CONFIG" \
    --data "$WORK/train-a" "$WORK/train-b" --out "$WORK/run-$CONFIG" --half-weights
else
  harvest train "$CONFIG" --data "$WORK/train-a" "$WORK/train-b" --out "$WORK/run-$CONFIG" --half-weights
fi
if [ "$CONFIG" = light ]; then
  # the shipped model: resumed at 4600 with a longer schedule on a third set, then at 9000
  # on two more sets aimed largely at leaf nodes, with the node-free frames as hard negatives
  harvest train light-long --data "$WORK/train-a" "$WORK/train-b" "$WORK/train-c" --out "$WORK/run-$CONFIG" --half-weights
  harvest train light-hard --data "$WORK/train-a" "$WORK/train-b" "$WORK/train-c" "$WORK/train-d" "$WORK/train-e" \
    --out "$WORK/run-$CONFIG" --half-weights
fi
harvest evaluate "$WORK/run-$CONFIG" --data "$WORK/test" --keep aimed --out "$WORK/report-$CONFIG"
echo "weights: $WORK/run-$CONFIG/weights.pt (config beside it); report: $WORK/report-$CONFIG/report.md"
