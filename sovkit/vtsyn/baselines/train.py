"""``sov train classifier|cgan|cvae|diffwave``: the shared trainer (vtSyn's ``fit``, ``Run``, condition stage).

A baseline run has the layout of a vtSyn run (config.yaml, run.json with ``model``, losses.jsonl,
loss PNGs, checkpoints/) with two stages: ``condition`` (vtSyn's own ResNet18 stage, or a copy
of another run's finished one with ``condition_from``) and the model's stage.
"""

from __future__ import annotations

import platform
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from sovkit.alignment.dataset import CHANNELS, DatasetError, PairedDataset
from sovkit.vtsyn.baselines import cgan, cvae, diffwave
from sovkit.vtsyn.baselines.config import KINDS, ModelsConfig, load_models_config, models_yaml
from sovkit.vtsyn.errors import CheckpointError, TrainingError
from sovkit.vtsyn.eval.classifier import ArrayBatches, ClassifierObjective, RoadCNN, fit_scale
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.data import EpochLoader, PairBatches, make_loader, steps_per_epoch
from sovkit.vtsyn.training.distributed import Context, make_context, shutdown
from sovkit.vtsyn.training.loop import FitResult, fit
from sovkit.vtsyn.training.rundir import Run
from sovkit.vtsyn.training.stages import Job
from sovkit.vtsyn.training.transform import TactileTransform


def open_run(cfg: ModelsConfig, dataset: Path, out: str | Path, kind: str, quiet: bool) -> tuple[Run, Context]:
    """Context (device, threads) and a started run directory marked with its ``model`` kind."""
    if not (dataset / "manifest.json").exists():
        raise DatasetError(f"{dataset}: no manifest.json, not a dataset")
    ctx = make_context(cfg.trainer(), quiet)
    run = Run(out, writer=ctx.is_main)
    run.start(models_yaml(cfg), dataset, f"{ctx.device} ({platform.processor() or platform.machine()}, "
              f"torch {torch.__version__})")  # fmt: skip
    run.update(model=kind)
    return run, ctx


def fit_arrays(stage: str, objective: nn.Module, tensors: dict[str, torch.Tensor], *, cfg: ModelsConfig, run: Run,
               ctx: Context, save: dict[str, nn.Module], extra: dict[str, Any], resume: bool = False,
               quiet: bool = False) -> FitResult:  # fmt: skip
    """vtSyn's ``fit`` over in-memory tensors (cached features, windows, labels)."""
    opt = cfg.optim(stage)
    ds = ArrayBatches(tensors)
    b = opt.batch_size // ctx.world

    pin = ctx.device.type == "cuda"
    batches = EpochLoader(ds, b, rank=ctx.rank, world=ctx.world, seed=cfg.seed, pin_memory=pin)
    torch.manual_seed(cfg.seed)
    return fit(stage, objective.to(ctx.device), ctx, opt, batches=batches,
               steps_per_epoch=steps_per_epoch(len(ds), b, ctx.world), run=run, save=save, extra=extra,
               config_text=models_yaml(cfg), resume=resume, quiet=quiet)  # fmt: skip


def fit_classifier(windows: npt.NDArray[np.float32], labels: list[str], classes: list[str], *, cfg: ModelsConfig,
                   run: Run, ctx: Context, source: str, resume: bool = False,
                   quiet: bool = False) -> RoadCNN:  # fmt: skip
    """Train the road-type CNN on windows [N, 3, L] m/s² with road-type labels (``source``: real or a model)."""
    index = {c: i for i, c in enumerate(classes)}
    keep = [i for i, lab in enumerate(labels) if lab in index]
    if not keep:
        raise TrainingError(f"classifier: no windows with a known road type ({source})")
    x = np.asarray(windows[keep], np.float32)
    torch.manual_seed(cfg.seed)  # the same initial weights whatever ran before
    model = RoadCNN(cfg.classifier, len(classes))
    model.scale.copy_(torch.from_numpy(fit_scale(x)))  # type: ignore[operator]
    y = torch.tensor([index[labels[i]] for i in keep], dtype=torch.long)
    run.update(classes=classes, trained_on=source)
    extra = {"classes": classes, "trained_on": source, "length": int(x.shape[2])}
    tensors = {"tactile": torch.from_numpy(x), "label": y}
    fit_arrays("classifier", ClassifierObjective(model), tensors, cfg=cfg, run=run, ctx=ctx,
               save={"classifier": model}, extra=extra, resume=resume, quiet=quiet)  # fmt: skip
    return model.eval()


def generator_tensors(cfg: ModelsConfig, dataset: Path) -> tuple[TactileTransform, dict[str, torch.Tensor]]:
    """The data transform fitted on the train split and every train pair through it: ``tactile`` [N, 3, L]
    in the models' units and ``speed`` [N] m/s (dataset order), exactly what vtSyn's VAE stage reads."""
    transform = TactileTransform.fit(cfg.data, PairedDataset(dataset, cfg.data.train_split))
    ds = PairBatches(dataset, cfg.data.train_split, transform=transform)
    batch = ds[list(range(len(ds)))]
    return transform, {"tactile": batch["tactile"], "speed": batch["speed"]}


def condition_stage(cfg: ModelsConfig, dataset: Path, run: Run, ctx: Context, *, condition_from: str | None,
                    quiet: bool) -> dict[str, Any]:  # fmt: skip
    """The finished condition checkpoint of this run: trained here, or copied from ``condition_from``."""
    path = ckpt.checkpoint_path(run.root, "condition")
    job = Job(cfg.trainer(), models_yaml(cfg), dataset, run, ctx, quiet=quiet)
    if condition_from is not None and not path.exists():
        src = ckpt.checkpoint_path(Path(condition_from), "condition")
        state = ckpt.load(src)
        if not state.get("done") or state["extra"].get("manifest_sha256") != job.manifest_sha:
            raise CheckpointError(f"{src}: unfinished or trained on another dataset")
        if ctx.is_main:
            path.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, path)
        run.update(condition_weights=f"{state['extra'].get('source')} (from {condition_from})")
    elif not path.exists():
        job.condition()
    return job.finished("condition")


@torch.no_grad()
def encode_features(encoder: nn.Module, ds: PairBatches, device: torch.device, quiet: bool = True) -> torch.Tensor:
    """Frozen image features [N, dim] of every pair of ``ds`` (dataset order)."""
    from tqdm import tqdm

    ds.tactile, ds.images = False, True
    encoder.eval()
    out = [encoder(b["image"].to(device)).float().cpu() for b in tqdm(
        make_loader(ds, len(ds), 64, shuffle=False, drop_last=False), desc="features", disable=quiet)]  # fmt: skip
    ds.tactile = True
    return torch.cat(out)


def build_generator(kind: str, cfg: ModelsConfig, length: int) -> tuple[nn.Module, nn.Module, dict[str, nn.Module]]:
    """(model to sample with, training objective, modules the checkpoint keeps) for a baseline kind."""
    dim, speed = cfg.condition.dim, cfg.condition.speed
    if kind == "cgan":
        gen, disc = cgan.Generator(cfg.cgan, dim, speed, length), cgan.Discriminator(cfg.cgan, dim, speed)
        return gen, cgan.CganObjective(gen, disc), {"model": gen, "discriminator": disc}
    if kind == "cvae":
        model = cvae.Cvae(cfg.cvae, dim, speed, length)
        return model, cvae.CvaeObjective(model), {"model": model}
    net = diffwave.DiffWave(cfg.diffwave, dim, speed)
    return net, diffwave.DiffwaveObjective(net, diffwave.schedule(cfg.diffwave)), {"model": net}


def train_model(kind: str, dataset: str | Path, config: str, out: str | Path, *, condition_from: str | None = None,
                resume: bool = False, quiet: bool = False) -> dict[str, Any]:  # fmt: skip
    """Train one of KINDS on the dataset's train split into the run directory ``out``."""
    if kind not in KINDS:
        raise TrainingError(f"unknown model {kind!r}: allowed {', '.join(KINDS)}")
    cfg, _ = load_models_config(config)
    root = Path(dataset)
    try:
        run, ctx = open_run(cfg, root, out, kind, quiet)
        split = cfg.data.train_split
        base = PairedDataset(root, split)
        if not len(base):
            raise TrainingError(f"{root}: no pairs in split {split!r}")
        if kind == "classifier":
            rows = [base.rows[j] for j in base.indices]
            labels = [str(r.get("road_type") or "") for r in rows]
            windows = np.asarray(base.tactile[np.asarray(base.indices, np.int64)], np.float32)
            classes = sorted({lab for lab in labels if lab})
            fit_classifier(windows, labels, classes, cfg=cfg, run=run, ctx=ctx, source="real", resume=resume,
                           quiet=quiet)  # fmt: skip
            return run.info()
        state = condition_stage(cfg, root, run, ctx, condition_from=condition_from, quiet=quiet)
        from sovkit.vtsyn.models.condition import ImageEncoder

        encoder = ImageEncoder(cfg.condition.dim).to(ctx.device)
        encoder.load_state_dict(state["model"]["encoder"])
        transform, tensors = generator_tensors(cfg, root)
        ds = PairBatches(root, split, transform=transform, crop_top=cfg.data.crop_top, image_size=cfg.data.image_size)
        tensors["feature"] = encode_features(encoder, ds, ctx.device, quiet)
        length = int(tensors["tactile"].shape[2])
        torch.manual_seed(cfg.seed)
        _, objective, save = build_generator(kind, cfg, length)
        run.update(tactile_scale=dict(zip(CHANNELS, (float(s) for s in transform.scale), strict=True)), length=length,
                   target=transform.target)  # fmt: skip
        extra = {**transform.state(), "length": length, "kind": kind}
        fit_arrays(kind, objective, tensors, cfg=cfg, run=run, ctx=ctx, save=save, extra=extra, resume=resume,
                   quiet=quiet)  # fmt: skip
        return run.info()
    finally:
        shutdown()
