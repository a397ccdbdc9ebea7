#!/bin/sh
# One command for models/edgefbg_temporal.onnx (its card: models/README.md):
#   sh models/recipes/edgefbg_temporal.sh [OUT]       (default OUT: runs/temporal)
# The shipped 3-spectra file continued as a model of the recent past (a causal filter over
# 11 frames, docs/design.md §4) on the realistic prior (preset `paper`), on new recordings
# in every epoch of the 24 known setups and of as many never-seen ones, then exported with
# its shape limits and input score and given a sigma per shape (docs/design.md §8).
# MINUTES (default 100) is the training budget, THREADS (default 2) torch's threads.
# CONFIG (default models/configs/temporal11_paper.yaml) and FILE (default edgefbg_temporal.onnx)
# run the same recipe with another network: models/configs/frames1_paper.yaml is its 3-spectra
# control (the same settings with no past), the arm that splits the recipe's gain between the
# past and the realistic prior (docs/experiments/2026-12-25-recent-past-on-realistic-motion.md).
# MIX (default none) names one more preset trained on in every epoch beside paper, with its own
# validation data: MIX=smooth keeps the smooth shape prior too (train --sim-mix).
# TWIN (default none) is a space-separated list of twin settings, SECTION.FIELD=VALUE, given to
# every recording the recipe simulates (training stream, validation, export and sigma data):
# TWIN=optics.bend_optics_scale=3 is the what-if twin of stronger between-plane optics
# (docs/physics.md §5, "Between-plane optics in the twin").
set -eu
OUT=${1:-runs/temporal}
MINUTES=${MINUTES:-100}
THREADS=${THREADS:-2}
CONFIG=${CONFIG:-models/configs/temporal11_paper.yaml}
FILE=${FILE:-edgefbg_temporal.onnx}
MIX=${MIX:-}
TWIN=${TWIN:-}
SETS=
TRAIN_SETS=
for S in $TWIN; do
    SETS="$SETS --set $S"
    TRAIN_SETS="$TRAIN_SETS --sim-set $S"
done
SETUP_STRIDE=sensor.setups_per_sensor=20000   # setup indices past 999 stay on sensor 0
mkdir -p "$OUT"
VAL=
VSEED=8
for P in paper $MIX; do
    # validation: new sessions of the known setups and never-seen setups (seed 8, no stream draws
    # them; a mixed prior's seed 9, so that its recordings' ids are not paper's: MIX is one preset)
    edgefbg simulate --preset "$P" --sessions 1 --seconds 0.55 --setups 24 --seed $VSEED $SETS -o "$OUT/val_known_${P}_s$VSEED.npz"
    edgefbg simulate --preset "$P" --sessions 1 --seconds 2 --setups 12 --first-setup 5000 --set $SETUP_STRIDE --seed $VSEED $SETS -o "$OUT/val_new_${P}_s$VSEED.npz"
    VAL="$VAL $OUT/val_known_${P}_s$VSEED.npz $OUT/val_new_${P}_s$VSEED.npz"
    VSEED=9
done
edgefbg train --data sim:paper --sim-setups 24 --sim-sessions 10 --sim-seconds 0.55 \
    --sim-new-setups --sim-known-setups 24 --sim-first-setup 1300 --sim-seed 7000 \
    --sim-set $SETUP_STRIDE $TRAIN_SETS --sim-mix $MIX --val $VAL \
    --config "$CONFIG" --init-from models/edgefbg_siamese.onnx \
    --threads "$THREADS" --max-minutes "$MINUTES" --no-progress -o "$OUT/t11"
# paper's part of the stream's first epoch again: what export learns the shape limits and input
# score from (a mixed prior's recordings there would share paper's recording ids)
edgefbg simulate --preset paper --sessions 10 --seconds 0.55 --setups 24 --seed 7000 $SETS -o "$OUT/stream_known.npz"
edgefbg simulate --preset paper --sessions 10 --seconds 0.55 --setups 24 --first-setup 1300 --set $SETUP_STRIDE --seed 7000 $SETS -o "$OUT/stream_new.npz"
edgefbg export "$OUT/t11" --training-data "$OUT/stream_known.npz" "$OUT/stream_new.npz" \
    --check "$OUT/val_known_paper_s8.npz" -o "$OUT/$FILE"
# the sigma per shape: the shipped file's two groups of recordings no stage saw
edgefbg simulate --preset paper --sessions 1 --seconds 3 --setups 24 --seed 1001 $SETS -o "$OUT/sigma_known_s1001.npz"
edgefbg simulate --preset paper --sessions 2 --seconds 3 --setups 12 --first-setup 36 --seed 5151 $SETS -o "$OUT/sigma_new_s5151.npz"
edgefbg uncertainty --model "$OUT/$FILE" --data "$OUT/sigma_known_s1001.npz" "$OUT/sigma_new_s5151.npz" --threads "$THREADS" -o "$OUT/$FILE"
edgefbg check model "$OUT/$FILE"
