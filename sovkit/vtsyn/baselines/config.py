"""Typed configuration of the evaluation-side models: road-type classifier, CGAN, CVAE, DiffWave.

One file holds all four (packaged ``tiny`` and ``paper``) plus the parts they share with
vtSyn (data, condition encoder), so every baseline sees the same images, crop, tactile
scale and condition as the vtSyn run it is compared with. No torch here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

from sovkit.configtools import to_dict
from sovkit.vtsyn.training.config import ConditionConfig, DataConfig, OptimConfig, TrainerConfig, load_yaml_config

KINDS = ("classifier", "cgan", "cvae", "diffwave")


@dataclass(frozen=True)
class ClassifierConfig:
    """1D CNN road-type classifier: strided Conv1d-BN-ReLU blocks, mean pool, FC (the FID features), FC."""

    channels: list[int] = field(default_factory=lambda: [16, 32, 64, 64])
    kernel: int = 7
    features: int = 32  # width of the penultimate layer = the feature space of FID
    dropout: float = 0.1
    normalize: Literal["dataset", "window"] = "dataset"  # divide mean-removed windows by a train-set std or their own
    train: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self) -> None:
        if not self.channels or self.kernel < 1 or self.kernel % 2 == 0 or self.features < 1:
            raise ValueError("need one or more channels, an odd kernel and features >= 1")


@dataclass(frozen=True)
class CganConfig:
    """Conditional GAN: MLP+upsampling-conv generator with tanh output, projection discriminator, hinge loss."""

    noise_dim: int = 64
    channels: list[int] = field(default_factory=lambda: [128, 64, 64, 32])  # generator, coarse to fine (x2 each)
    disc_channels: list[int] = field(default_factory=lambda: [32, 64, 128, 128])  # discriminator (stride 2 each)
    train: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self) -> None:
        if not self.channels or not self.disc_channels or self.noise_dim < 1:
            raise ValueError("need generator and discriminator channels and noise_dim >= 1")


@dataclass(frozen=True)
class CvaeConfig:
    """Conditional VAE: conv encoder q(z | x, c), the CGAN's generator shape as decoder p(x | z, c)."""

    latent_dim: int = 64
    channels: list[int] = field(default_factory=lambda: [128, 64, 64, 32])  # decoder, coarse to fine; encoder mirrors
    kl_weight: float = 1e-3
    train: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self) -> None:
        if not self.channels or self.latent_dim < 1 or self.kl_weight < 0:
            raise ValueError("need channels, latent_dim >= 1 and kl_weight >= 0")


@dataclass(frozen=True)
class DiffwaveConfig:
    """DiffWave in signal space: non-causal dilated residual convs, global image condition, linear betas."""

    residual_channels: int = 64
    layers: int = 20
    dilation_cycle: int = 10  # dilation 2^(i mod cycle)
    steps: int = 50  # T (DiffWave's base model: 50, beta 1e-4..0.05)
    beta_start: float = 1e-4
    beta_end: float = 0.05
    train: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self) -> None:
        if self.layers < 1 or self.dilation_cycle < 1 or self.residual_channels < 1 or self.steps < 2:
            raise ValueError("need layers, dilation_cycle, residual_channels >= 1 and steps >= 2")


@dataclass(frozen=True)
class ModelsConfig:
    """The whole file (``config.yaml`` of a classifier or baseline run)."""

    name: str = "custom"
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["auto", "fp32", "bf16", "fp16"] = "fp32"
    threads: int = 0
    data: DataConfig = field(default_factory=DataConfig)
    condition: ConditionConfig = field(default_factory=ConditionConfig)
    classifier: ClassifierConfig = field(default_factory=ClassifierConfig)
    cgan: CganConfig = field(default_factory=CganConfig)
    cvae: CvaeConfig = field(default_factory=CvaeConfig)
    diffwave: DiffwaveConfig = field(default_factory=DiffwaveConfig)

    def trainer(self) -> TrainerConfig:
        """The shared part as a vtSyn config: device/precision context and the condition stage use it."""
        return TrainerConfig(name=self.name, seed=self.seed, device=self.device, precision=self.precision,
                             threads=self.threads, data=self.data, condition=self.condition)  # fmt: skip

    def optim(self, kind: str) -> OptimConfig:
        sections: dict[str, OptimConfig] = {
            "classifier": self.classifier.train, "cgan": self.cgan.train,
            "cvae": self.cvae.train, "diffwave": self.diffwave.train,
        }  # fmt: skip
        return sections[kind]


def load_models_config(name_or_path: str) -> tuple[ModelsConfig, str]:
    """A packaged config (tiny, small, paper, paper-exact) or a YAML file; returns the validated config and its text."""
    configs = Path(str(resources.files("sovkit.vtsyn.baselines") / "configs"))
    return load_yaml_config(ModelsConfig, name_or_path, configs, "models config")


def models_yaml(cfg: ModelsConfig) -> str:
    """The resolved configuration as YAML (every field spelled out)."""
    import yaml

    return str(yaml.safe_dump(to_dict(cfg), sort_keys=False))
