# Baselines of the paper's Tables II-III at a size comparable to vtSyn's paper config (which
# the paper leaves unstated for them too); data and condition equal vtSyn's paper config.
# DiffWave: its base model (64 residual channels, 30 layers, dilation cycle 10, T = 50, beta 1e-4..0.05).
name: paper-exact
seed: 0
data: {workers: 4, scale_percentile: 99.5, speed_norm: false, wheel_radius_m: 0.30, target: signal, crop_top: 0.4, image_size: [224, 224]}
condition:
  dim: 256
  weights: null
  pretrain: true
  mode: frozen
  speed: false
  train: {epochs: 15, batch_size: 64, lr: 3.0e-4, weight_decay: 1.0e-4, warmup_steps: 200, checkpoint_every: 2000}
classifier:
  channels: [32, 64, 128, 128, 256]
  kernel: 7
  features: 64
  dropout: 0.2
  normalize: dataset
  train: {epochs: 60, batch_size: 64, lr: 1.0e-3, weight_decay: 1.0e-4, warmup_steps: 200, checkpoint_every: 2000}
cgan:
  noise_dim: 128
  channels: [256, 128, 128, 64, 64, 32]
  disc_channels: [32, 64, 128, 256, 256, 256]
  train: {epochs: 300, batch_size: 64, lr: 2.0e-4, warmup_steps: 500, checkpoint_every: 5000}
cvae:
  latent_dim: 128
  channels: [256, 128, 128, 64, 64, 32]
  kl_weight: 1.0e-3
  train: {epochs: 200, batch_size: 64, lr: 1.0e-3, weight_decay: 1.0e-4, warmup_steps: 500, checkpoint_every: 5000}
diffwave:
  residual_channels: 64
  layers: 30
  dilation_cycle: 10
  steps: 50
  beta_start: 1.0e-4
  beta_end: 0.05
  train: {epochs: 300, batch_size: 64, lr: 2.0e-4, warmup_steps: 1000, checkpoint_every: 5000}
