"""Synthesis from a trained run: images (+ speed) -> tactile windows [N, 3, L] in m/s²."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from sovkit.vtsyn.errors import CheckpointError
from sovkit.vtsyn.models.condition import ImageEncoder
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.models.template import SyncTemplate, split_sync
from sovkit.vtsyn.models.texture import Texture
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.config import TrainerConfig, parse_config
from sovkit.vtsyn.training.data import image_loader
from sovkit.vtsyn.training.objectives import Denoiser
from sovkit.vtsyn.training.transform import TactileTransform


@dataclass
class Synthesizer:
    """The frozen pieces of a run: VAE decoder, image encoder, EMA denoiser, schedule, scales."""

    cfg: TrainerConfig
    vae: TactileVAE
    encoder: ImageEncoder
    denoiser: Denoiser
    diffusion: GaussianDiffusion
    transform: TactileTransform  # m/s² <-> the VAE's units (scale, speed gain, template)
    latent_mean: torch.Tensor  # [Cz] per-channel normalisation of the latents
    latent_std: torch.Tensor  # [Cz]
    length: int
    device: torch.device
    texture: Texture | None = None  # set: the decoder's dropped road texture is drawn and added

    @classmethod
    def from_run(cls, run: str | Path, device: str | torch.device = "cpu") -> Synthesizer:
        root, dev = Path(run), torch.device(device)
        states = {s: ckpt.load(ckpt.checkpoint_path(root, s), dev) for s in ("vae", "condition", "diffusion")}
        if not all(s["done"] for s in states.values()):
            raise CheckpointError(f"{root}: a stage is unfinished; finish it with `sov train ... --resume`")
        diff = states["diffusion"]
        cfg = parse_config(diff["config"])
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        vae = TactileVAE(cfg.vae).to(dev)
        vae.load_state_dict(states["vae"]["model"]["vae"])
        encoder = ImageEncoder(cfg.condition.dim).to(dev)
        encoder.load_state_dict(diff["model"].get("encoder") or states["condition"]["model"]["encoder"])
        denoiser = Denoiser(cfg).to(dev)
        ema = diff.get("ema")
        if ema is not None:
            ema = {k.removeprefix("shadow."): v for k, v in ema.items() if k.startswith("shadow.")}
        denoiser.load_state_dict(ema if ema is not None else diff["model"]["denoiser"])
        dc = cfg.diffusion
        return cls(
            cfg,
            vae.eval(),
            encoder.eval(),
            denoiser.eval(),
            GaussianDiffusion(dc.steps, dc.beta_start, dc.beta_end, dc.sigma).to(dev),
            TactileTransform.from_state(diff["extra"]),
            torch.tensor(diff["extra"]["latent_mean"], device=dev),
            torch.tensor(diff["extra"]["latent_std"], device=dev),
            int(diff["extra"]["length"]),
            dev,
            None if diff["extra"].get("texture") is None else Texture.from_state(diff["extra"]["texture"]),
        )

    @torch.no_grad()
    def features(self, images: Sequence[str | Path], batch: int = 64, workers: int | None = None) -> torch.Tensor:
        """Image files -> condition features [N, dim] (same crop and resize as training), the JPEGs decoded
        by ``workers`` loader processes (default: the config's ``data.workers``) while the encoder runs."""
        d = self.cfg.data
        cuda = self.device.type == "cuda"
        loader = image_loader(images, d.crop_top, d.image_size, batch=batch,
                              workers=d.workers if workers is None else workers, pin_memory=cuda)  # fmt: skip
        out = [self.encoder(x.to(self.device, non_blocking=cuda)).float() for x in loader]
        return torch.cat(out) if out else torch.zeros(0, self.cfg.condition.dim, device=self.device)

    @torch.no_grad()
    def generate(
        self,
        features: torch.Tensor,
        speed: torch.Tensor,
        *,
        sampler: str | None = None,
        steps: int | None = None,
        guidance: float | None = None,
        eta: float | None = None,
        seed: int = 0,
        batch: int = 256,
    ) -> npt.NDArray[np.float32]:
        """Features [N, dim], speeds [N] m/s -> windows [N, 3, L] float32 m/s² (defaults: config ``sample``)."""
        sc = self.cfg.sample
        sampler = sc.sampler if sampler is None else sampler
        steps = sc.steps if steps is None else steps
        guidance = sc.guidance if guidance is None else guidance
        eta = sc.eta if eta is None else eta
        gen = torch.Generator(self.device).manual_seed(seed)
        cz, lz = self.cfg.vae.latent_channels, self.length // self.vae.factor
        out = []
        for i in range(0, len(features), batch):
            f = features[i : i + batch].to(self.device)
            v = speed[i : i + batch].to(self.device, torch.float32)

            cond = self.denoiser.condition(f, v) if guidance == 1.0 else None  # cached over the steps

            def eps(x: torch.Tensor, t: torch.Tensor, f: torch.Tensor = f, v: torch.Tensor = v,
                    cond: torch.Tensor | None = cond) -> torch.Tensor:  # fmt: skip
                if cond is not None:
                    return self.denoiser.cached(x, t, cond)
                return self.denoiser.guided(x, t, f, v, guidance)

            z = self.diffusion.sample(eps, (len(f), cz, lz), sampler, steps, eta=eta, generator=gen, device=self.device)
            x = self.vae.decoder(z * self.latent_std[None, :, None] + self.latent_mean[None, :, None])
            x_np, vv = x.float().cpu().numpy(), v.cpu().numpy()
            rng = np.random.default_rng([seed, i])  # wheel phase and texture phases: no image shows them
            if self.texture is not None:
                x_np = x_np + self.texture.render(f.double().cpu().numpy(), vv, x_np.shape[-1], rng)
            out.append(self.transform.from_model(x_np, vv, rng))  # [b, 3, L] m/s²
        return np.concatenate(out).astype(np.float32)

    @property
    def target(self) -> str:
        """What the model generates: ``signal`` (the whole window, the paper) or ``residual``."""
        return self.transform.target

    @property
    def template(self) -> SyncTemplate | None:
        return self.transform.template

    @torch.no_grad()
    def reconstruct(
        self, windows: npt.NDArray[np.float32], speed: npt.ArrayLike, road: npt.NDArray[np.float32] | None = None
    ) -> npt.NDArray[np.float32]:
        """m/s² windows [N, 3, L] through the VAE (latent mean) and back to m/s²."""
        sync = np.zeros_like(windows)
        if self.template is not None:  # the VAE sees the residual; the true synchronous part is added back
            sync = split_sync(windows, road)[0]
        x = torch.from_numpy(self.transform.to_model(windows, speed, road)).to(self.device)
        out = self.vae.decoder(self.vae.encoder(x)[0]).float().cpu().numpy()
        back: npt.NDArray[np.float32] = (out * self.transform.gain(speed)).astype(np.float32) + sync
        return back

    def speed_factor(self, speed: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """[N]: speed_gain of these speeds (ones without speed normalisation)."""
        return self.transform.speed_factor(speed)

    def gain(self, speed: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """[N, 3, 1] factor between the model's [-1, 1] and m/s² for windows at these speeds."""
        return self.transform.gain(speed)
