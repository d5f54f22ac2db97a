"""Training: config, data, objectives, stages, the loop, checkpoints, the run directory, DDP."""
