# Base configuration for a stage-1 (`layers`, Table A1) search on a small CPU budget
# (docs/tuning.md): the paper preset with one-dim z-scaling and absolute-coordinate targets
# (M1), as the paper's stage-1 network was trained (Fig. 3 caption), and batch size 64 so that
# a few-thousand-sample twin subset still gives ~50 optimizer steps per epoch. Stage 1 samples
# the layers, dropout and optimizer into it; `epochs` is replaced by --max-epochs.
model: cnn
arch:
  conv:
  - channels: 176
    kernel: 10
    pool: 0
  - channels: 120
    kernel: 10
    pool: 2
  - channels: 48
    kernel: 10
    pool: 2
  - channels: 96
    kernel: 10
    pool: 0
  - channels: 48
    kernel: 10
    pool: 2
  - channels: 232
    kernel: 10
    pool: 0
  - channels: 224
    kernel: 10
    pool: 3
  dropout: 0.1
  head_hidden: 0
  conv_padding: same
  pool_padding: same
  in_channels: 3
  length: 125
  outputs: 63
optim:
  name: adamw
  lr: 0.001
  weight_decay: 0.0001
  momentum: 0.0
  rho: 0.7
loss:
  name: huber
  delta: 1.0
siamese:
  margin: 0.5
  alpha: 0.7
  delta: 2.2
  low_pct: 1.0
  high_pct: 25.0
  band: 0.01
  percentile_pairs: 200000
  genuine_k: 8
  imposter_tries: 200
input_scaling: zscore1d
target_scaling: M1
epochs: 100
batch_size: 64
patience: 10
seed: 0
device: cpu
max_minutes: null
threads: 0
init_from: null
