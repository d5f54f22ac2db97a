"""The three stages (VAE, condition encoder, latent diffusion) and the whole chain."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np
from torch import nn
from torch.utils.data import Dataset

from sovkit.alignment.dataset import CHANNELS, PairedDataset, sha256_file
from sovkit.errors import ConfigError
from sovkit.vtsyn.errors import TrainingError
from sovkit.vtsyn.models.condition import ImageEncoder, LabelHead, load_backbone
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.models.template import pick
from sovkit.vtsyn.models.texture import Texture, edges
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.cache import CachedPairs, encode_all
from sovkit.vtsyn.training.config import OptimConfig, TrainerConfig
from sovkit.vtsyn.training.data import (
    BatchAssembly,
    EpochLoader,
    PairBatches,
    label_of,
    speeds_of,
    steps_per_epoch,
)
from sovkit.vtsyn.training.distributed import Context
from sovkit.vtsyn.training.loop import EMA, FitResult, fit
from sovkit.vtsyn.training.objectives import DiffusionObjective, LabelObjective, VaeObjective, build_denoiser
from sovkit.vtsyn.training.rundir import Run
from sovkit.vtsyn.training.stream import ShardIndex, StreamedBatches, is_shard_url, scan, stream_loader
from sovkit.vtsyn.training.stream import steps_per_epoch as stream_steps
from sovkit.vtsyn.training.transform import TactileTransform

STAGES = ("vae", "condition", "diffusion")


class Job:
    """One ``sov train`` invocation: config, dataset, run directory, process context."""

    def __init__(
        self,
        cfg: TrainerConfig,
        text: str,
        dataset: str | Path,
        run: Run,
        ctx: Context,
        *,
        resume: bool = False,
        stop_after: int | None = None,
        quiet: bool = False,
    ) -> None:
        self.cfg, self.text, self.run, self.ctx = cfg, text, run, ctx
        self.resume, self.stop_after, self.quiet = resume, stop_after, quiet
        self.shards = ShardIndex(str(dataset)) if is_shard_url(str(dataset)) else None
        self.dataset = Path(dataset)
        self._shard_rows: list[dict[str, Any]] | None = None  # the train split's rows, from the first scan
        self.manifest_sha = self.shards.manifest_sha if self.shards else sha256_file(self.dataset / "manifest.json")

    def local_batch(self, opt: OptimConfig) -> int:
        if opt.batch_size % self.ctx.world:
            raise ConfigError(f"batch_size {opt.batch_size} is not divisible by {self.ctx.world} processes")
        return opt.batch_size // self.ctx.world

    def streamed(
        self, assembly: BatchAssembly, batch: int, *, epoch: int = 0, skip: int = 0, shuffle: bool = True,
        rank: int = 0, world: int = 1, drop_last: bool = True,
    ) -> StreamedBatches:  # fmt: skip
        """One rank's batches of the train split from the shards."""
        if self.shards is None:
            raise TrainingError("not training from shards")
        d = self.cfg.data
        return StreamedBatches(
            self.shards, d.train_split, batch, assembly.from_pairs, seed=self.cfg.seed, epoch=epoch, skip=skip,
            rank=rank, world=world, shuffle=shuffle and d.shuffle, buffer=d.shuffle_buffer, drop_last=drop_last,
            images=assembly.images,
        )  # fmt: skip

    def fit(
        self,
        stage: str,
        objective: nn.Module,
        ds: Dataset[Any] | BatchAssembly,
        n: int,
        opt: OptimConfig,
        *,
        workers: int,
        save: dict[str, nn.Module],
        extra: dict[str, Any],
        **kw: Any,
    ) -> FitResult:
        b, c, shuffle = self.local_batch(opt), self.ctx, self.cfg.data.shuffle
        stream = self.shards is not None and not isinstance(ds, CachedPairs)
        batches: Callable[[int, int], Any]
        if stream and self.shards is not None:
            assembly = cast(BatchAssembly, ds)

            def batches(epoch: int, skip: int) -> Any:
                part = self.streamed(assembly, b, epoch=epoch, skip=skip, rank=c.rank, world=c.world)
                return stream_loader(part, workers)

            per_epoch = stream_steps(self.shards, self.cfg.data.train_split, b, c.world)
        else:  # one loader for the run: its workers persist, its batches are pinned for a CUDA device
            batches = EpochLoader(cast(Dataset[Any], ds), b, rank=c.rank, world=c.world, seed=self.cfg.seed,
                                  shuffle=shuffle, workers=workers, pin_memory=c.device.type == "cuda")  # fmt: skip
            per_epoch = steps_per_epoch(n, b, c.world)
        extra = {**extra, "manifest_sha256": self.manifest_sha}
        return fit(
            stage,
            objective.to(c.device),
            c,
            opt,
            batches=batches,
            steps_per_epoch=per_epoch,
            run=self.run,
            save=save,
            extra=extra,
            config_text=self.text,
            resume=self.resume,
            stop_after=self.stop_after,
            quiet=self.quiet,
            **kw,
        )

    def ordered(self, ds: BatchAssembly) -> Any:
        """A pass over the train split's shards in dataset order, every pair once (batches of 64)."""
        d = self.cfg.data
        return lambda: stream_loader(self.streamed(ds, 64, shuffle=False, drop_last=False), d.workers)

    def finished(self, stage: str) -> dict[str, Any]:
        return ckpt.load_finished(self.run.root, stage, self.manifest_sha)

    def train_rows(self, picks: Any = ()) -> tuple[list[dict[str, Any]], Any, Any]:
        """The train split's index rows, and the windows and road residuals at positions ``picks``."""
        split = self.cfg.data.train_split
        if self.shards is not None and self._shard_rows is not None and not len(picks):
            rows, win, road = self._shard_rows, np.zeros((0, 3, self.shards.length), np.float32), None
        elif self.shards is not None:  # one pass over the shards; later stages reuse its rows
            rows, win, road = scan(self.shards, split, picks)
            self._shard_rows = rows
        else:
            base = PairedDataset(self.dataset, split)
            idx = np.asarray(base.indices, dtype=np.int64)[np.asarray(picks, dtype=np.int64)]
            rows = [base.rows[j] for j in base.indices]
            win = np.asarray(base.tactile[idx], dtype=np.float32)
            road = None if base.road is None else np.asarray(base.road[idx], dtype=np.float32)
        if not rows:
            raise TrainingError(f"{self.dataset}: no pairs in split {split!r}")
        return rows, win, road

    def length(self) -> int:
        if self.shards is not None:
            return self.shards.length
        return int(PairedDataset(self.dataset).tactile.shape[2])

    def vae_data(self) -> tuple[TactileTransform, BatchAssembly]:
        """The data transform fitted on the train split and the VAE stage's pairs through it."""
        split = self.cfg.data.train_split
        if self.shards is None:
            base = PairedDataset(self.dataset, split)
            if not len(base):
                raise TrainingError(f"{self.dataset}: no pairs in split {split!r}")
            transform = TactileTransform.fit(self.cfg.data, base)
            return transform, PairBatches(self.dataset, split, transform=transform)
        picks = pick(self.shards.pairs(split))
        rows, win, road = self.train_rows(picks)
        transform = TactileTransform.fit_windows(self.cfg.data, [rows[p] for p in picks], win, road)
        return transform, BatchAssembly(transform=transform)

    def vae(self) -> FitResult:
        cfg = self.cfg
        transform, ds = self.vae_data()
        n = len(ds) if isinstance(ds, PairBatches) else self.shards.pairs(cfg.data.train_split)  # type: ignore[union-attr]
        vae = TactileVAE(cfg.vae)
        length = self.length()
        if length % vae.factor:
            raise ConfigError(f"vae: window length {length} is not divisible by the VAE's downsampling {vae.factor}")
        self.run.update(tactile_scale=dict(zip(CHANNELS, (float(s) for s in transform.scale), strict=True)),
                        length=length)  # fmt: skip
        extra = {**transform.state(), "length": length}
        return self.fit(
            "vae",
            VaeObjective(vae),
            ds,
            n,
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
        rows = self.train_rows()[0]
        classes = sorted({label_of(r) for r in rows})
        head = LabelHead(encoder, len(classes))
        opt = cfg.train
        if cfg.pretrain:
            source += f" + pretrained on {len(classes)} road_type x lighting labels ({opt.epochs} epochs)"
        else:
            opt = OptimConfig(epochs=0, batch_size=opt.batch_size, lr=opt.lr)
        self.ctx.say(f"condition: {source}")
        self.run.update(condition_weights=source)
        look: dict[str, Any] = {
            "tactile": False,
            "images": True,
            "crop_top": d.crop_top,
            "image_size": d.image_size,
            "classes": classes,
        }
        ds = BatchAssembly(**look) if self.shards is not None else PairBatches(self.dataset, d.train_split, **look)
        extra = {"classes": classes, "source": source}
        save = {"encoder": encoder, "head": head.head}
        return self.fit("condition", LabelObjective(head), ds, len(rows), opt, workers=d.workers, save=save,
                        extra=extra)  # fmt: skip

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
        look: dict[str, Any] = {
            "transform": transform,
            "images": True,
            "crop_top": d.crop_top,
            "image_size": d.image_size,
        }
        ds: BatchAssembly
        ordered = None
        if self.shards is not None:
            if finetune:
                raise ConfigError("condition.mode finetune trains from the dataset directory, not from shards")
            ds = BatchAssembly(**look)
            ordered = self.ordered(ds)
            speeds = speeds_of(self.train_rows()[0])
        else:
            ds = PairBatches(self.dataset, d.train_split, **look)
            speeds = ds.speeds()
        residual = transform.template is not None
        cuts = edges(int(vae_state["extra"]["length"])) if residual and not finetune else None
        latents, features, errors = encode_all(vae, None if finetune else encoder.eval(), ds, d.workers, dev,
                                               cuts=cuts, batches=ordered)  # fmt: skip
        texture = None if cuts is None else Texture.fit(features.double().numpy(), speeds, errors, cuts).state()
        mean, std = latents.mean(dim=(0, 2)), latents.std(dim=(0, 2)).clamp_min(1e-6)  # [Cz] each
        self.ctx.say(f"diffusion: {len(latents)} latents {tuple(latents.shape[1:])}, std {std.mean():.3g}")
        normalised = (latents - mean[None, :, None]) / std[None, :, None]
        tensors = {"latent": normalised, **({} if finetune else {"feature": features})}
        cached = CachedPairs(ds if isinstance(ds, PairBatches) else None, tensors, images=finetune, speeds=speeds)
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
            len(cached),
            dc.train,
            workers=d.workers if finetune else 0,
            save=save,
            extra=extra,
            ema=ema,
            ema_of=denoiser,
        )
