"""Typed trainer configuration, validated like the rig (a bad field is one error naming it).

No torch here: ``sov train --help`` and config checks work without it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal, TypeVar

from sovkit.configtools import build, read_yaml, to_dict
from sovkit.errors import ConfigError

PACKAGED = ("tiny", "small", "paper", "paper-exact")
C = TypeVar("C")


@dataclass(frozen=True)
class OptimConfig:
    """One stage's optimisation: AdamW with linear warm-up, then a constant rate."""

    epochs: int = 10
    batch_size: int = 32  # global: split evenly over the processes
    lr: float = 1e-3
    weight_decay: float = 0.0
    warmup_steps: int = 0
    grad_clip: float = 1.0  # max gradient norm; 0 = off
    log_every: int = 1  # steps between host syncs: the loss read back, checked for NaN and logged
    checkpoint_every: int = 200  # steps; the stage's end always writes one

    def __post_init__(self) -> None:
        if self.epochs < 0 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError("need epochs >= 0, batch_size >= 1, lr > 0")
        if self.log_every < 1 or self.checkpoint_every < 1:
            raise ValueError("log_every and checkpoint_every: need >= 1 step")


@dataclass(frozen=True)
class DataConfig:
    """How pairs are read: scale of the windows, image crop and size, loader workers."""

    workers: int = 2
    scale_percentile: float = 99.5  # per-channel scale = this percentile of |a| on the train split
    speed_norm: bool = True  # also divide each window by g + v^2 / wheel_radius (its keyframe speed v)
    wheel_radius_m: float = 0.30
    target: Literal["signal", "residual"] = "signal"  # signal: the paper; residual: template + generated road part
    crop_top: float = 0.4  # fraction of the image height cut from the top (sky, far field)
    image_size: tuple[int, int] = (64, 64)  # H, W after the crop
    train_split: str = "train"
    shuffle: bool = True  # false: every epoch in dataset order (to compare a directory with its shards)
    shuffle_buffer: int = 1000  # training from shards: pairs in the bounded shuffle buffer (per process)

    def __post_init__(self) -> None:
        if self.shuffle_buffer < 1:
            raise ValueError("shuffle_buffer: need >= 1")
        if not 0 <= self.crop_top < 1:
            raise ValueError("crop_top: need 0 <= crop_top < 1")
        if not 50 <= self.scale_percentile <= 100:
            raise ValueError("scale_percentile: need 50..100")


@dataclass(frozen=True)
class VaeConfig:
    """1D VAE: four ConvLayers (attention after the second), a final Conv1d to the latent."""

    channels: list[int] = field(default_factory=lambda: [32, 32, 64, 64])
    strides: list[int] = field(default_factory=lambda: [2, 2, 2, 1])
    latent_channels: int = 4
    latent_stride: int = 1  # stride of the final Conv1d (sets the latent length with `strides`)
    heads: int = 4
    kl_weight: float = 1e-4
    train: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self) -> None:
        if len(self.channels) != 4 or len(self.strides) != 4:
            raise ValueError("channels and strides: need four entries (the paper's four ConvLayers)")
        if any(s not in (1, 2) for s in [*self.strides, self.latent_stride]):
            raise ValueError("strides: each must be 1 or 2")
        if self.channels[1] % self.heads:
            raise ValueError("heads must divide channels[1] (the attention width)")


@dataclass(frozen=True)
class ConditionConfig:
    """ResNet18 image encoder (last layer -> `dim`) plus the keyframe speed."""

    dim: int = 256
    weights: str | None = None  # a torchvision resnet18 state_dict file (e.g. ImageNet); null = random init
    pretrain: bool = True  # train the encoder on road_type x lighting labels before diffusion
    mode: Literal["frozen", "finetune"] = "frozen"  # frozen: features cached once per run
    speed: bool = True  # add an embedding of the keyframe speed (RTK) to the image condition
    train: OptimConfig = field(default_factory=OptimConfig)


@dataclass(frozen=True)
class UNetConfig:
    """Conditional 1D U-Net over the latent."""

    channels: list[int] = field(default_factory=lambda: [64, 128])
    blocks: int = 1  # residual blocks per level
    time_dim: int = 128
    attention: bool = False  # self-attention in the middle block
    dropout: float = 0.0

    def __post_init__(self) -> None:
        if not self.channels or any(c % 8 for c in self.channels):
            raise ValueError("channels: need one or more multiples of 8 (GroupNorm groups)")


@dataclass(frozen=True)
class DiffusionConfig:
    """DDPM in the VAE latent (the paper's linear schedule) and its training."""

    steps: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    sigma: Literal["beta", "posterior"] = "beta"  # ancestral variance: beta_t (paper Eq. 12) or the posterior's
    cond_dropout: float = 0.1  # classifier-free guidance: share of samples trained without condition
    ema: float = 0.995
    train: OptimConfig = field(default_factory=OptimConfig)


@dataclass(frozen=True)
class SampleConfig:
    """Defaults of ``sov sample`` (each overridable on the command line)."""

    sampler: Literal["ddpm", "ddim"] = "ddim"
    steps: int = 50
    guidance: float = 1.0
    eta: float = 0.0


@dataclass(frozen=True)
class TrainerConfig:
    """The whole vtSyn configuration (``config.yaml`` of a run)."""

    name: str = "custom"
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["auto", "fp32", "bf16", "fp16"] = "auto"  # auto: bf16/fp16 autocast on CUDA, fp32 on CPU
    compile: bool = False  # torch.compile the training objective
    compile_backend: str = "inductor"  # torch.compile's backend ("eager": dynamo tracing only, a cheap check)
    threads: int = 0  # torch intra-op threads; 0 = torch's default
    data: DataConfig = field(default_factory=DataConfig)
    vae: VaeConfig = field(default_factory=VaeConfig)
    condition: ConditionConfig = field(default_factory=ConditionConfig)
    unet: UNetConfig = field(default_factory=UNetConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    sample: SampleConfig = field(default_factory=SampleConfig)


def packaged_config(name: str) -> Path:
    """Path of a packaged config (tiny, small, paper, paper-exact)."""
    return Path(str(resources.files("sovkit.vtsyn") / "configs" / f"{name}.yaml"))


def load_yaml_config(cls: type[C], name_or_path: str, packaged_dir: Path, what: str) -> tuple[C, str]:
    """A packaged config (PACKAGED: ``packaged_dir/<name>.yaml``) or a YAML file, validated as ``cls``.

    Returns the config and its text; a bad field is one ConfigError naming the file and the field.
    """
    path = packaged_dir / f"{name_or_path}.yaml" if name_or_path in PACKAGED else Path(name_or_path)
    if name_or_path not in PACKAGED and not path.exists():
        raise ConfigError(f"{name_or_path}: no such config file; packaged configs: {', '.join(PACKAGED)}")
    data, text = read_yaml(path, what)
    try:
        return build(cls, data), text
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def load_config(name_or_path: str) -> tuple[TrainerConfig, str]:
    """A packaged config by name or a YAML file; returns the validated config and its text."""
    return load_yaml_config(TrainerConfig, name_or_path, packaged_config("tiny").parent, "trainer config")


def parse_config(text: str) -> TrainerConfig:
    """A config from YAML text (the copy stored in a run or a checkpoint)."""
    import yaml

    return build(TrainerConfig, yaml.safe_load(text))


def config_yaml(cfg: TrainerConfig) -> str:
    """The resolved configuration as YAML (every field spelled out)."""
    import yaml

    return str(yaml.safe_dump(to_dict(cfg), sort_keys=False))
