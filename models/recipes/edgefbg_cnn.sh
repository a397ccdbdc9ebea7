#!/bin/sh
# One command for models/edgefbg_cnn.onnx (its card: models/README.md), from random weights:
#   sh models/recipes/edgefbg_cnn.sh [OUT]       (default OUT: runs/cnn)
# The plain paper CNN with SiLU on the smooth prior (preset `smooth`, named `paper` when the
# file was trained), new recordings in every epoch (docs/design.md §8): stage 1 from random
# weights (run once on one thread, then resumed on two, as the file was), stage 2 at a lower
# learning rate, scored on the test part of seed 7's sessions split (edgefbg.metrics), then
# exported with its shape limits and input score, learned from stage 2's first epoch.
# STAGE1_MINUTES (30, then 108 resumed) and STAGE2_MINUTES (23) are the training budgets:
# ~2.8 h in all on 2 cores. The run directories under OUT/ resume where a run was cut.
set -eu
OUT=${1:-runs/cnn}
STAGE1_MINUTES=${STAGE1_MINUTES:-30}
STAGE1_RESUMED_MINUTES=${STAGE1_RESUMED_MINUTES:-108}
STAGE2_MINUTES=${STAGE2_MINUTES:-23}
WIDE="--set shape.curvature_rms=7.0 --set shape.session_scale_sd=0.6"   # training's wider motion
mkdir -p "$OUT"
edgefbg simulate --preset smooth --sessions 40 --setups 24 --seconds 0.55 --rate 100 --seed 7 -o "$OUT/test_s7.npz"
edgefbg simulate --preset smooth --sessions 4 --setups 24 --seconds 0.55 --seed 8 -o "$OUT/val_s8.npz"
edgefbg simulate --preset smooth --sessions 4 --setups 24 --first-setup 30 --seconds 0.55 --seed 8 -o "$OUT/val_new_s8.npz"
# the stream of both stages: 8 new setups per epoch and new recordings of the 24 known ones
C="--data sim:smooth --sim-setups 8 --sim-sessions 30 --sim-seconds 0.55 --sim-new-setups --sim-known-setups 24 --sim-set shape.curvature_rms=7.0 --sim-set shape.session_scale_sd=0.6 --val $OUT/val_s8.npz $OUT/val_new_s8.npz --no-progress"
# stage 1: setups 60.. (8 new ones per epoch) and the 24 known ones
edgefbg train $C \
    --sim-seed 6000 --sim-first-setup 60 --config models/configs/cnn24_multi_silu.yaml \
    --threads 1 --max-minutes "$STAGE1_MINUTES" -o "$OUT/silu_long"
edgefbg train $C \
    --sim-seed 6000 --sim-first-setup 60 --config models/configs/cnn24_multi_silu.yaml \
    --threads 2 --max-minutes "$STAGE1_RESUMED_MINUTES" -o "$OUT/silu_long"
# stage 2: setups 448.. and the 24 known ones, lr 3e-5
edgefbg train $C \
    --sim-seed 6100 --sim-first-setup 448 --config models/configs/cnn24_multi_silu_cont.yaml \
    --init-from "$OUT/silu_long" --threads 2 --max-minutes "$STAGE2_MINUTES" \
    -o "$OUT/silu_cont"
edgefbg evaluate --model "$OUT/silu_cont" --data "$OUT/test_s7.npz" --split sessions --seed 0 --part test -o "$OUT/eval"
cp "$OUT/eval/metrics.json" "$OUT/silu_cont/test_metrics.json"   # export writes it as edgefbg.metrics
# stage 2's first epoch again: what export learns the shape limits and input score from
edgefbg simulate --preset smooth --sessions 30 --seconds 0.55 --setups 8 --first-setup 448 --seed 6100 $WIDE -o "$OUT/stream_new.npz"
edgefbg simulate --preset smooth --sessions 30 --seconds 0.55 --setups 24 --seed 6100 $WIDE -o "$OUT/stream_known.npz"
edgefbg export "$OUT/silu_cont" --training-data "$OUT/stream_new.npz" "$OUT/stream_known.npz" \
    --check "$OUT/val_s8.npz" -o "$OUT/edgefbg_cnn.onnx"
edgefbg check model "$OUT/edgefbg_cnn.onnx"
