#!/bin/sh
# One command for models/edgefbg_siamese.onnx, infer's default (its card: models/README.md),
# from the shipped models/edgefbg_cnn.onnx (or FROM, e.g. the run directory OUT/silu_cont of
# models/recipes/edgefbg_cnn.sh):
#   sh models/recipes/edgefbg_siamese.sh [OUT]       (default OUT: runs/siamese)
# Two Siamese continuations (the paper's Eq. 2, α 0.6, partners from other setups) on the
# smooth prior, new recordings in every epoch: the first on a stream that is half never-seen
# setups, the second with every recording at its own read-out noise. Then scored on the test
# part of seed 7's sessions split (edgefbg.metrics), exported with its shape limits and input
# score (the second stage's first epoch), and given a sigma per shape (docs/design.md §4, §8).
# STAGE1_MINUTES (75) and STAGE2_MINUTES (72) are the training budgets, on one thread each as
# the file was trained: ~2.5 h in all. The run directories under OUT/ resume where one was cut.
set -eu
OUT=${1:-runs/siamese}
FROM=${FROM:-models/edgefbg_cnn.onnx}
STAGE1_MINUTES=${STAGE1_MINUTES:-75}
STAGE2_MINUTES=${STAGE2_MINUTES:-72}
mkdir -p "$OUT"
edgefbg simulate --preset smooth --sessions 40 --setups 24 --seconds 0.55 --rate 100 --seed 7 -o "$OUT/test_s7.npz"
edgefbg simulate --preset smooth --sessions 4 --setups 24 --seconds 0.55 --seed 8 -o "$OUT/val_s8.npz"
edgefbg simulate --preset smooth --sessions 4 --setups 24 --first-setup 30 --seconds 0.55 --seed 8 -o "$OUT/val_new_s8.npz"
# both stages: 24 new setups per epoch and new recordings of the 24 known ones, wider motion
S="--data sim:smooth --sim-setups 24 --sim-sessions 20 --sim-seconds 0.55 --sim-new-setups --sim-known-setups 24 --sim-set shape.curvature_rms=7.0 --sim-set shape.session_scale_sd=0.6 --val $OUT/val_s8.npz $OUT/val_new_s8.npz --config models/configs/siamese24_multi_silu_tip.yaml --threads 1 --no-progress"
edgefbg train $S --sim-seed 6300 --sim-first-setup 616 --init-from "$FROM" \
    --max-minutes "$STAGE1_MINUTES" -o "$OUT/siam_tip"
edgefbg train $S --sim-seed 6400 --sim-first-setup 1000 --sim-set sensor.setups_per_sensor=20000 \
    --sim-set nuisance.session_noise_log_sd=0.35 --init-from "$OUT/siam_tip" \
    --max-minutes "$STAGE2_MINUTES" -o "$OUT/siam_noise"
edgefbg evaluate --model "$OUT/siam_noise" --data "$OUT/test_s7.npz" --split sessions --seed 0 --part test -o "$OUT/eval_noise"
cp "$OUT/eval_noise/metrics.json" "$OUT/siam_noise/test_metrics.json"   # export writes it as edgefbg.metrics
# the second stage's first epoch again: what export learns the shape limits and input score from
WIDE="--set shape.curvature_rms=7.0 --set shape.session_scale_sd=0.6"
NOISY="--set sensor.setups_per_sensor=20000 --set nuisance.session_noise_log_sd=0.35"
edgefbg simulate --preset smooth --sessions 20 --seconds 0.55 --setups 24 --first-setup 1000 --seed 6400 $WIDE $NOISY -o "$OUT/stream_new.npz"
edgefbg simulate --preset smooth --sessions 20 --seconds 0.55 --setups 24 --seed 6400 $WIDE $NOISY -o "$OUT/stream_known.npz"
edgefbg export "$OUT/siam_noise" --training-data "$OUT/stream_new.npz" "$OUT/stream_known.npz" \
    --check "$OUT/val_s8.npz" -o "$OUT/edgefbg_siamese.onnx"
# the sigma per shape (half a minute): two groups of recordings no stage saw, realistic prior
edgefbg simulate --preset paper --sessions 1 --seconds 3 --setups 24 --seed 1001 -o "$OUT/sigma_known_s1001.npz"
edgefbg simulate --preset paper --sessions 2 --seconds 3 --setups 12 --first-setup 36 --seed 5151 -o "$OUT/sigma_new_s5151.npz"
edgefbg uncertainty --model "$OUT/edgefbg_siamese.onnx" --data "$OUT/sigma_known_s1001.npz" "$OUT/sigma_new_s5151.npz" --threads 2 -o "$OUT/edgefbg_siamese.onnx"
edgefbg check model "$OUT/edgefbg_siamese.onnx"
