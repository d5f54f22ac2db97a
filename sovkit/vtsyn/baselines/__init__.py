"""Baselines of the paper's Tables II-III (CGAN, CVAE, DiffWave) and the road-type classifier's config."""

from sovkit.vtsyn.baselines.config import KINDS, ModelsConfig, load_models_config

__all__ = ["KINDS", "ModelsConfig", "load_models_config"]
