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
  activation: silu
optim:
  name: adamw
  lr: 5.0e-05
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
  genuine_from: any
  imposter_tries: 200
  partner_grad: true
input_scaling: zscore_multi
input_normalization: none
input_noise_floor: 0.0
target_scaling: curvature_bishop
curvature:
  stations: 9
  segments: 60
  prior: spline
  components: 8
temporal:
  frames: 1
  reset_after_ms: 50.0
  chunk: 32
  freeze_norm: true
epochs: 100
batch_size: 128
patience: 100
select_on: tip_median
lr_schedule: plateau
lr_factor: 0.5
lr_patience: 3
min_lr: 1.0e-06
warmup_steps: 0
ema_decay: 0.999
seed: 0
device: cpu
max_minutes: null
threads: 0
precision: auto
init_from: null
init_scaling: source
