# The paper's model with every deviation of the defaults switched to the paper's choice
# (docs/vtsyn.md, "paper-exact"): no speed condition, no speed normalisation, the whole window
# as the target (no wheel-synchronous template), ancestral sampling by Eq. 12 with sigma^2 = beta
# over all T = 1000 steps. Sizes as `paper`. Align for it with `sov align --config paper-exact`
# (reference at the wheel, RTK-only odometry, a keyframe every frame).
name: paper-exact
seed: 0
data: {workers: 4, scale_percentile: 99.5, speed_norm: false, wheel_radius_m: 0.30, target: signal, crop_top: 0.4, image_size: [224, 224]}
vae:
  channels: [64, 128, 128, 256]
  strides: [2, 2, 2, 2]
  latent_channels: 8
  latent_stride: 1
  heads: 4
  kl_weight: 1.0e-5
  train: {epochs: 100, batch_size: 64, lr: 1.0e-3, weight_decay: 1.0e-4, warmup_steps: 500, log_every: 20, checkpoint_every: 2000}
condition:
  dim: 256
  weights: null
  pretrain: true
  mode: frozen
  speed: false
  train: {epochs: 15, batch_size: 64, lr: 3.0e-4, weight_decay: 1.0e-4, warmup_steps: 200, log_every: 20, checkpoint_every: 2000}
unet:
  channels: [64, 128, 256]
  blocks: 2
  time_dim: 256
  attention: true
  dropout: 0.1
diffusion:
  steps: 1000
  beta_start: 1.0e-4
  beta_end: 0.02
  sigma: beta
  cond_dropout: 0.1
  ema: 0.999
  train: {epochs: 300, batch_size: 128, lr: 2.0e-4, weight_decay: 0.0, warmup_steps: 1000, log_every: 20, checkpoint_every: 5000}
sample: {sampler: ddpm, steps: 1000, guidance: 1.0, eta: 1.0}  # Eq. 12: ancestral, all T steps, sigma^2 = beta
