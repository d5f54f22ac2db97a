# Trains in well under a minute on 2 CPU cores (tests, `sov demo`). Not a model to report.
name: tiny
seed: 0
threads: 1  # tiny tensors: one thread is fastest, and robust on a shared machine
data: {workers: 1, scale_percentile: 99.5, speed_norm: true, wheel_radius_m: 0.30, target: residual, crop_top: 0.4, image_size: [48, 64]}
vae:
  channels: [32, 32, 48, 48]
  strides: [2, 2, 2, 1]
  latent_channels: 4
  latent_stride: 1
  heads: 4
  kl_weight: 1.0e-5
  train: {epochs: 12, batch_size: 32, lr: 3.0e-3, warmup_steps: 10, checkpoint_every: 1000}
condition:
  dim: 256
  weights: null
  pretrain: true
  mode: frozen
  speed: true
  train: {epochs: 1, batch_size: 32, lr: 2.0e-3, weight_decay: 1.0e-4, checkpoint_every: 1000}
unet:
  channels: [32, 64]
  blocks: 1
  time_dim: 64
  attention: false
  dropout: 0.0
diffusion:
  steps: 1000
  beta_start: 1.0e-4
  beta_end: 0.02
  sigma: beta
  cond_dropout: 0.1
  ema: 0.99
  train: {epochs: 60, batch_size: 48, lr: 2.0e-3, warmup_steps: 20, checkpoint_every: 1000}
sample: {sampler: ddim, steps: 50, guidance: 1.0, eta: 1.0}  # eta 1: stochastic, as good as 1000-step DDPM here
