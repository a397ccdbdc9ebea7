model: siamese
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
  lr: 0.000015
  weight_decay: 0.0001
  momentum: 0.0
  rho: 0.7
loss:
  name: huber
  delta: 1.0
siamese:
  margin: 0.5
  alpha: 0.6
  delta: 1.0
  low_pct: 1.0
  high_pct: 25.0
  band: 0.01
  percentile_pairs: 200000
  genuine_k: 8
  genuine_from: other_setups
  imposter_tries: 200
  partner_grad: false
input_scaling: zscore_multi
target_scaling: curvature_bishop
curvature:
  stations: 9
  segments: 60
epochs: 100
batch_size: 128
patience: 100
lr_schedule: plateau
ema_decay: 0.999
select_on: tip_median
lr_factor: 0.5
lr_patience: 3
min_lr: 1.0e-06
seed: 0
device: cpu
max_minutes: null
threads: 0
precision: auto
init_from: null
input_noise_floor: 3.0
