"""Sampling: the synthesizer (run -> windows) and the samples contract (samples.npy + samples.parquet)."""
