"""Does a VAE keep the road? The real-trained CNN's accuracy on a run's VAE reconstructions of the test windows.

Run: python benchmarks/vae_probe.py RUN DATASET CLASSIFIER_RUN   (after benchmarks/reproduce_tables.py;
train a VAE alone with `sov train vae DATASET --config FILE --out RUN`). Prints JSON.
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from sovkit.alignment.dataset import PairedDataset
from sovkit.vtsyn.eval.classifier import apply
from sovkit.vtsyn.eval.downstream import load_classifier
from sovkit.vtsyn.models.template import split_sync
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.config import parse_config
from sovkit.vtsyn.training.transform import TactileTransform, speeds_of

run, ds, clf_run = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
st = ckpt.load(ckpt.checkpoint_path(run, "vae"))
cfg = parse_config(st["config"])
vae = TactileVAE(cfg.vae)
vae.load_state_dict(st["model"]["vae"])
vae.eval()
t = TactileTransform.from_state(st["extra"])
clf, classes = load_classifier(clf_run)
te = PairedDataset(ds, "test")
rows = [te.rows[j] for j in te.indices]
real = np.asarray(te.tactile[np.asarray(te.indices)], np.float32)
road = None if te.road is None else np.asarray(te.road[np.asarray(te.indices)], np.float32)
v = speeds_of(rows)
y = np.asarray([classes.index(r["road_type"]) for r in rows])
sync = split_sync(real, road)[0] if t.template is not None else 0
with torch.no_grad():
    x = torch.from_numpy(t.to_model(real, v, road))
    rec = vae.decoder(vae.encoder(x)[0]).numpy()
w = rec * t.gain(v) + sync
print(
    json.dumps(
        {
            "latent": [cfg.vae.latent_channels, 512 // vae.factor],
            "recon_accuracy": float((apply(clf, w)[0] == y).mean()),
            "rmse_model_units": float(np.sqrt(((rec - x.numpy()) ** 2).mean())),
        }
    )
)
