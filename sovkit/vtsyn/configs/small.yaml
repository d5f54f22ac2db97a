# Between `tiny` and `paper`: the size of the CPU-scale reproduction of Tables II-III
# (benchmarks/reproduce_tables.py: ~2,000 train pairs of 512 points; vtSyn's three stages
# in about half an hour on 2 CPU cores). Same choices as `paper` (docs/vtsyn.md), smaller
# networks and images, fewer epochs.
name: small
seed: 0
threads: 2
data: {workers: 1, scale_percentile: 99.5, speed_norm: true, wheel_radius_m: 0.30, target: residual, crop_top: 0.4, image_size: [64, 96]}
vae:
  channels: [32, 48, 64, 64]
  strides: [2, 2, 2, 1]
  latent_channels: 4
  latent_stride: 1
  heads: 4
  kl_weight: 1.0e-5
  train: {epochs: 30, batch_size: 32, lr: 2.0e-3, weight_decay: 1.0e-4, warmup_steps: 50, checkpoint_every: 2000}
condition:
  dim: 256
  weights: null
  pretrain: true
  mode: frozen
  speed: true
  train: {epochs: 4, batch_size: 32, lr: 1.0e-3, weight_decay: 1.0e-4, warmup_steps: 20, checkpoint_every: 2000}
unet:
  channels: [48, 96]
  blocks: 1
  time_dim: 96
  attention: false
  dropout: 0.0
diffusion:
  steps: 1000
  beta_start: 1.0e-4
  beta_end: 0.02
  sigma: beta
  cond_dropout: 0.1
  ema: 0.995
  train: {epochs: 120, batch_size: 64, lr: 1.0e-3, warmup_steps: 100, checkpoint_every: 2000}
sample: {sampler: ddim, steps: 50, guidance: 1.0, eta: 1.0}
