# Classifier and baselines at the size of vtSyn's `small` config (the CPU-scale reproduction,
# benchmarks/reproduce_tables.py); data and condition equal vtSyn's small config.
name: small
seed: 0
threads: 2
data: {workers: 0, scale_percentile: 99.5, speed_norm: true, wheel_radius_m: 0.30, target: residual, crop_top: 0.4, image_size: [64, 96]}
condition:
  dim: 256
  weights: null
  pretrain: true
  mode: frozen
  speed: true
  train: {epochs: 4, batch_size: 32, lr: 1.0e-3, weight_decay: 1.0e-4, warmup_steps: 20, checkpoint_every: 2000}
classifier:
  channels: [16, 32, 64, 64]
  kernel: 7
  features: 32
  dropout: 0.1
  normalize: dataset
  train: {epochs: 25, batch_size: 32, lr: 2.0e-3, weight_decay: 1.0e-4, checkpoint_every: 2000}
cgan:
  noise_dim: 32
  channels: [96, 64, 48, 32]
  disc_channels: [32, 48, 64, 64]
  train: {epochs: 60, batch_size: 32, lr: 5.0e-4, checkpoint_every: 2000}
cvae:
  latent_dim: 32
  channels: [96, 64, 48, 32]
  kl_weight: 1.0e-3
  train: {epochs: 60, batch_size: 32, lr: 1.0e-3, checkpoint_every: 2000}
diffwave:
  residual_channels: 32
  layers: 10
  dilation_cycle: 10
  steps: 50
  beta_start: 1.0e-4
  beta_end: 0.05
  train: {epochs: 60, batch_size: 32, lr: 1.0e-3, warmup_steps: 50, checkpoint_every: 2000}
