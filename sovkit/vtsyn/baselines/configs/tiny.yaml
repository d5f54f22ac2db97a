# Classifier and baselines at test size: each trains in seconds on 2 CPU cores. Not models to report.
# data and condition match vtSyn's tiny config, so a baseline can share a vtSyn run's encoder
# (`sov train cgan DATASET --condition-from RUN`).
name: tiny
seed: 0
threads: 1  # on a shared 2-core machine two OpenMP threads can be 10x slower than one
data: {workers: 0, scale_percentile: 99.5, speed_norm: true, wheel_radius_m: 0.30, target: residual, crop_top: 0.4, image_size: [48, 64]}
condition:
  dim: 256
  weights: null
  pretrain: true
  mode: frozen
  speed: true
  train: {epochs: 3, batch_size: 32, lr: 2.0e-3, weight_decay: 1.0e-4, checkpoint_every: 1000}
classifier:
  channels: [16, 32, 32, 32]
  kernel: 7
  features: 16
  dropout: 0.1
  normalize: dataset
  train: {epochs: 15, batch_size: 32, lr: 3.0e-3, weight_decay: 1.0e-4, checkpoint_every: 1000}
cgan:
  noise_dim: 16
  channels: [64, 32, 32, 16]
  disc_channels: [16, 32, 32, 32]
  train: {epochs: 20, batch_size: 32, lr: 1.0e-3, checkpoint_every: 1000}
cvae:
  latent_dim: 16
  channels: [64, 32, 32, 16]
  kl_weight: 1.0e-3
  train: {epochs: 15, batch_size: 32, lr: 2.0e-3, checkpoint_every: 1000}
diffwave:
  residual_channels: 16
  layers: 6
  dilation_cycle: 6
  steps: 50
  beta_start: 1.0e-4
  beta_end: 0.05
  train: {epochs: 20, batch_size: 32, lr: 2.0e-3, warmup_steps: 10, checkpoint_every: 1000}
