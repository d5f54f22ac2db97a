"""The three stages (VAE, condition encoder, latent diffusion) and the whole chain."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import nn
from torch.utils.data import Dataset

from sovkit.alignment.dataset import CHANNELS, PairedDataset, sha256_file
from sovkit.errors import ConfigError
from sovkit.vtsyn.errors import TrainingError
from sovkit.vtsyn.models.condition import ImageEncoder, LabelHead, load_backbone
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.models.texture import Texture, edges
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.cache import CachedPairs, encode_all
from sovkit.vtsyn.training.config import OptimConfig, TrainerConfig
from sovkit.vtsyn.training.data import PairBatches, label_of, make_loader, steps_per_epoch
from sovkit.vtsyn.training.distributed import Context
from sovkit.vtsyn.training.loop import EMA, FitResult, fit
from sovkit.vtsyn.training.objectives import DiffusionObjective, LabelObjective, VaeObjective, build_denoiser
from sovkit.vtsyn.training.rundir import Run
from sovkit.vtsyn.training.transform import TactileTransform

STAGES = ("vae", "condition", "diffusion")


class Job:
    """One ``sov train`` invocation: config, dataset, run directory, process context."""

    def __init__(
        self,
        cfg: TrainerConfig,
        text: str,
        dataset: Path,
        run: Run,
        ctx: Context,
        *,
        resume: bool = False,
        stop_after: int | None = None,
        quiet: bool = False,
    ) -> None:
        self.cfg, self.text, self.dataset, self.run, self.ctx = cfg, text, dataset, run, ctx
        self.resume, self.stop_after, self.quiet = resume, stop_after, quiet
        self.manifest_sha = sha256_file(dataset / "manifest.json")

    def local_batch(self, opt: OptimConfig) -> int:
        if opt.batch_size % self.ctx.world:
            raise ConfigError(f"batch_size {opt.batch_size} is not divisible by {self.ctx.world} processes")
        return opt.batch_size // self.ctx.world

    def fit(
        self,
        stage: str,
        objective: nn.Module,
        ds: Dataset[Any],
        n: int,
        opt: OptimConfig,
        *,
        workers: int,
        save: dict[str, nn.Module],
        extra: dict[str, Any],
        **kw: Any,
    ) -> FitResult:
        b, c = self.local_batch(opt), self.ctx

        def batches(epoch: int, skip: int) -> Any:
            return make_loader(
                ds, n, b, rank=c.rank, world=c.world, seed=self.cfg.seed, epoch=epoch, skip=skip, workers=workers
            )

        extra = {**extra, "manifest_sha256": self.manifest_sha}
        return fit(
            stage,
            objective.to(c.device),
            c,
            opt,
            batches=batches,
            steps_per_epoch=steps_per_epoch(n, b, c.world),
            run=self.run,
            save=save,
            extra=extra,
            config_text=self.text,
            resume=self.resume,
            stop_after=self.stop_after,
            quiet=self.quiet,
            **kw,
        )

    def finished(self, stage: str) -> dict[str, Any]:
        return ckpt.load_finished(self.run.root, stage, self.manifest_sha)

    def vae_data(self) -> tuple[TactileTransform, PairBatches]:
        """The data transform fitted on the train split and the VAE stage's pairs through it."""
        split = self.cfg.data.train_split
        base = PairedDataset(self.dataset, split)
        if not len(base):
            raise TrainingError(f"{self.dataset}: no pairs in split {split!r}")
        transform = TactileTransform.fit(self.cfg.data, base)
        return transform, PairBatches(self.dataset, split, transform=transform)

    def vae(self) -> FitResult:
        cfg = self.cfg
        transform, ds = self.vae_data()
        base = ds.base
        vae = TactileVAE(cfg.vae)
        length = int(base.tactile.shape[2])
        if length % vae.factor:
            raise ConfigError(f"vae: window length {length} is not divisible by the VAE's downsampling {vae.factor}")
        self.run.update(tactile_scale=dict(zip(CHANNELS, (float(s) for s in transform.scale), strict=True)),
                        length=length)  # fmt: skip
        extra = {**transform.state(), "length": length}
        return self.fit(
            "vae",
            VaeObjective(vae),
            ds,
            len(ds),
            cfg.vae.train,
            workers=cfg.data.workers,
            save={"vae": vae},
            extra=extra,
        )

    def condition(self) -> FitResult:
        cfg = self.cfg.condition
        encoder = ImageEncoder(cfg.dim)
        source = load_backbone(encoder, cfg.weights) if cfg.weights else "random init"
        d = self.cfg.data
        rows = PairedDataset(self.dataset, d.train_split)
        classes = sorted({label_of(rows.rows[j]) for j in rows.indices})
        head = LabelHead(encoder, len(classes))
        opt = cfg.train
        if cfg.pretrain:
            source += f" + pretrained on {len(classes)} road_type x lighting labels ({opt.epochs} epochs)"
        else:
            opt = OptimConfig(epochs=0, batch_size=opt.batch_size, lr=opt.lr)
        self.ctx.say(f"condition: {source}")
        self.run.update(condition_weights=source)
        ds = PairBatches(
            self.dataset,
            d.train_split,
            tactile=False,
            images=True,
            crop_top=d.crop_top,
            image_size=d.image_size,
            classes=classes,
        )
        extra = {"classes": classes, "source": source}
        save = {"encoder": encoder, "head": head.head}
        return self.fit("condition", LabelObjective(head), ds, len(ds), opt, workers=d.workers, save=save, extra=extra)

    def diffusion(self) -> FitResult:
        cfg, d, dev = self.cfg, self.cfg.data, self.ctx.device
        vae_state, cond_state = self.finished("vae"), self.finished("condition")
        vae = TactileVAE(cfg.vae).to(dev)
        vae.load_state_dict(vae_state["model"]["vae"])
        vae.eval().requires_grad_(False)
        encoder = ImageEncoder(cfg.condition.dim).to(dev)
        encoder.load_state_dict(cond_state["model"]["encoder"])
        finetune = cfg.condition.mode == "finetune"
        transform = TactileTransform.from_state(vae_state["extra"])
        ds = PairBatches(
            self.dataset,
            d.train_split,
            transform=transform,
            images=True,
            crop_top=d.crop_top,
            image_size=d.image_size,
        )
        residual = transform.template is not None
        cuts = edges(int(vae_state["extra"]["length"])) if residual and not finetune else None
        latents, features, errors = encode_all(vae, None if finetune else encoder.eval(), ds, d.workers, dev, cuts=cuts)
        speeds = ds.speeds()
        texture = None if cuts is None else Texture.fit(features.double().numpy(), speeds, errors, cuts).state()
        mean, std = latents.mean(dim=(0, 2)), latents.std(dim=(0, 2)).clamp_min(1e-6)  # [Cz] each
        self.ctx.say(f"diffusion: {len(ds)} latents {tuple(latents.shape[1:])}, std {std.mean():.3g}")
        normalised = (latents - mean[None, :, None]) / std[None, :, None]
        cached = CachedPairs(ds, {"latent": normalised, **({} if finetune else {"feature": features})}, images=finetune)
        denoiser = build_denoiser(cfg)
        dc = cfg.diffusion
        diffusion = GaussianDiffusion(dc.steps, dc.beta_start, dc.beta_end, dc.sigma)
        trainable = encoder.train() if finetune else None
        objective = DiffusionObjective(denoiser, diffusion, dc.cond_dropout, trainable)
        save: dict[str, nn.Module] = {"denoiser": denoiser, **({"encoder": encoder} if finetune else {})}
        extra = {
            "latent_mean": mean.tolist(),
            "latent_std": std.tolist(),
            **transform.state(),
            "length": vae_state["extra"]["length"],
            "texture": texture,
        }
        ema = EMA(denoiser, dc.ema).to(dev)
        return self.fit(
            "diffusion",
            objective,
            cached,
            len(ds),
            dc.train,
            workers=d.workers if finetune else 0,
            save=save,
            extra=extra,
            ema=ema,
            ema_of=denoiser,
        )
