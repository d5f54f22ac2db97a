"""The model side of online synesthesia: one keyframe JPEG (+ speed) -> a window, and its score.

:class:`LiveModel` is what ``sov record --predict`` and ``sov predict`` load (lazily, so the
recorder needs torch only with ``--predict``). It wraps a run's :class:`Synthesizer` (DDIM
with the condition embedded once per keyframe, see ``Denoiser.condition``) and scores a
prediction against the realised window with the evaluation's own figures
(:func:`sovkit.vtsyn.eval.scores.freq_ssim`, RMSE) and, given one, the road-type classifier
of ``sov train classifier``.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt
import torch

from sovkit.errors import ConfigError
from sovkit.vtsyn.eval.scores import freq_ssim, squared_error
from sovkit.vtsyn.sampling.synthesizer import Synthesizer
from sovkit.vtsyn.training.checkpoint import checkpoint_path
from sovkit.vtsyn.training.data import decode_image, images_to_tensor

if TYPE_CHECKING:
    from sovkit.acquisition.online import OnlineModel, OnlinePredictor

    class ServedModel(OnlineModel, Protocol):
        """A LiveModel or a ModelProcess (vtsyn/live/worker.py)."""

        def window_params(self) -> dict[str, Any]: ...


F32 = npt.NDArray[np.float32]


def check_run(run: Path) -> None:
    """A clear one-line error unless ``run`` is a finished vtSyn run directory."""
    if not run.is_dir():
        raise ConfigError(f"--predict {run}: not a directory (give a `sov train all` run)")
    if not (run / "run.json").is_file() or not checkpoint_path(run, "diffusion").is_file():
        raise ConfigError(f"--predict {run}: not a vtSyn run (needs run.json and checkpoints/diffusion.pt)")


class LiveModel:
    """A trained run, ready for one keyframe at a time (see the module docstring)."""

    def __init__(self, synth: Synthesizer, model_id: str, *, sampler: str | None = None, steps: int | None = None,
                 run: Path | None = None) -> None:  # fmt: skip
        self.synth, self.model_id, self.run = synth, model_id, run
        sc = synth.cfg.sample
        self.sampler = sampler or sc.sampler
        ddim = self.sampler == "ddim"
        self.steps = int(steps if steps is not None else sc.steps) if ddim else synth.diffusion.steps
        self.length = synth.length
        self.classes: list[str] = []
        self._clf: Any = None

    @classmethod
    def from_run(
        cls,
        run: str | Path,
        *,
        device: str = "cpu",
        sampler: str | None = None,
        steps: int | None = None,
        classifier: str | Path | None = None,
    ) -> LiveModel:
        """A finished `sov train all` run (and optionally a `sov train classifier` run for the verdicts)."""
        root = Path(run)
        check_run(root)
        digest = hashlib.sha256(checkpoint_path(root, "diffusion").read_bytes()).hexdigest()[:12]
        model = cls(Synthesizer.from_run(root, device), f"{root.resolve().name}@{digest}", sampler=sampler,
                    steps=steps, run=root)  # fmt: skip
        if classifier is not None:
            from sovkit.vtsyn.eval.downstream import load_classifier

            model._clf, model.classes = load_classifier(Path(classifier), device)
        return model

    def window_params(self) -> dict[str, Any]:
        """The alignment parameters of the run's dataset (d_near, d_far, length, ...), else its length."""
        params: dict[str, Any] = {}
        info = json.loads((self.run / "run.json").read_text()) if self.run is not None else {}
        manifest = Path(str(info.get("dataset", ""))) / "manifest.json"
        if info and manifest.is_file():
            params = dict(json.loads(manifest.read_text()).get("params", {}))
        params["length"] = self.length
        return params

    @torch.no_grad()
    def predict(self, jpeg: bytes, speed_mps: float, seed: int = 0) -> F32:
        """[3, L] m/s² for one keyframe JPEG at ``speed_mps``."""
        d = self.synth.cfg.data
        img = decode_image(io.BytesIO(jpeg), d.crop_top, d.image_size)
        f = self.synth.encoder(images_to_tensor(np.array(img[None])).to(self.synth.device)).float()
        v = torch.tensor([float(speed_mps)], device=self.synth.device)
        out: F32 = self.synth.generate(f, v, sampler=self.sampler, steps=self.steps, seed=seed)[0]
        return out

    def score(self, predicted: F32, realised: F32) -> dict[str, Any]:
        """freq ssim, RMSE and the classifier's classes of the prediction and the realised window."""
        p, r = predicted[None].astype(np.float64), realised[None].astype(np.float64)
        out: dict[str, Any] = {
            "freq_ssim": float(freq_ssim(r, p)[0]),
            "rmse": float(np.sqrt(squared_error(r, p)[0])),
            "predicted_class": "",
            "realised_class": "",
        }
        if self._clf is not None:
            from sovkit.vtsyn.eval.classifier import apply

            classes, _ = apply(self._clf, np.stack([predicted, realised]).astype(np.float32))
            out["predicted_class"], out["realised_class"] = (self.classes[int(c)] for c in classes)
        return out

    def warm_up(self, jpeg: bytes | None = None, n: int = 3) -> list[float]:
        """Run ``n`` predictions (first-call allocations out of the way); their latencies in ms."""
        import time

        from PIL import Image

        if jpeg is None:
            buf = io.BytesIO()
            Image.new("RGB", (160, 90), (90, 90, 90)).save(buf, "JPEG")
            jpeg = buf.getvalue()
        lat = []
        for i in range(n):
            t = time.perf_counter()
            self.predict(jpeg, 10.0, seed=i)
            lat.append((time.perf_counter() - t) * 1e3)
        return lat


def build_predictor(
    model: ServedModel,
    geometry: dict[str, Any],
    wheel: str,
    camera: str,
    *,
    every_m: float = 2.0,
    realtime: bool = True,
) -> OnlinePredictor:
    """The recorder's online predictor for ``model`` on a rig's (or a log's) geometry."""
    from dataclasses import fields

    from sovkit.acquisition.online import OnlinePredictor
    from sovkit.alignment.windows import WindowParams, lever_arm_of

    known = {f.name for f in fields(WindowParams)}
    p = {k: v for k, v in model.window_params().items() if k in known}
    params = WindowParams(**{**p, "odometry": "rtk", "channels": "raw", "keyframe_every_m": every_m})
    lever = lever_arm_of(geometry, wheel, camera, params.reference)
    return OnlinePredictor(model, params, lever, wheel, camera, every_m=every_m, realtime=realtime)
