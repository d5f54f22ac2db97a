"""One ``sov evaluate``'s vtSyn runs, each loaded once, and their image features, each computed once.

A vtSyn run is asked for the condition features of the same images several times: its own
synthesis, the nearest-neighbour baseline (its encoder's feature space) and the shuffled-condition
control, each for the evaluation and the train split. Decoding, cropping and resizing every JPEG
and running the ResNet is the costly part; here it happens once per (run, list of images).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from sovkit.vtsyn.sampling.synthesizer import Synthesizer


@dataclass
class SynthCache:
    """Synthesizers by run directory and their features [N, dim] by (run, image files)."""

    device: str | torch.device = "cpu"
    computed: int = 0  # feature passes run (each decodes its images once)
    reused: int = 0  # feature requests answered from the cache
    _synths: dict[Path, Synthesizer] = field(default_factory=dict)
    _features: dict[tuple[Path, tuple[str, ...]], torch.Tensor] = field(default_factory=dict)

    def synthesizer(self, run: str | Path) -> Synthesizer:
        key = Path(run).resolve()
        if key not in self._synths:
            self._synths[key] = Synthesizer.from_run(key, self.device)
        return self._synths[key]

    def features(self, run: str | Path, images: Sequence[str | Path]) -> torch.Tensor:
        """The run's condition features of ``images`` (in that order); do not modify the tensor returned."""
        key = (Path(run).resolve(), tuple(str(p) for p in images))
        if key in self._features:
            self.reused += 1
        else:
            self._features[key] = self.synthesizer(run).features(images)
            self.computed += 1
        return self._features[key]

    def stats(self) -> dict[str, int]:
        """Runs loaded, feature passes computed and requests reused (``results.json`` ``feature_cache``)."""
        return {"runs": len(self._synths), "computed": self.computed, "reused": self.reused}
