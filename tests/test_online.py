"""Online synesthesia: `sov record --predict` on the fake rig, `sov predict` on a log, `sov evaluate --log`.

One tiny run (and a road-type classifier) is trained once for the module on a simulated
drive at 10 m/s over three roads, with the smallest settings that train (a few epochs).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch  # noqa: F401  (the dev extra brings torch: these tests never skip)
import yaml

from sovkit.acquisition.reader import LogReader
from sovkit.alignment.pipeline import align_log
from sovkit.alignment.windows import WindowParams
from sovkit.drivers.tire.frame import FrameV1Parser
from sovkit.schemas.imu import ImuCodec
from sovkit.schemas.raw import RawChunkCodec
from sovkit.schemas.registry import decoder
from sovkit.tools.cli import main
from tests.conftest import shared, sov_cmd, wait_for
from tests.eval_data import shortened
from tests.vtsyn_data import ALIGN, _run

# a tiny run and a classifier trained, two real-time recordings: minutes on a busy machine
pytestmark = pytest.mark.timeout(900)

DRIVE = """
scenario: online-test
seed: 21
route:
  - {road: asphalt, length: 120, lighting: day}
  - {road: gravel, length: 120, lighting: day}
  - {road: muddy, length: 120, lighting: day}
speed:
  - {phase: accelerate, to: 10.0, accel: 5.0}
  - {phase: cruise, distance: 400}
camera: {width: 160, height: 90, fps: 30}
"""
LIVE: dict[str, Any] = {
    "scenario": "online-live",
    "seed": 22,
    "route": [{"road": "asphalt", "length": 100}, {"road": "gravel", "length": 100}],
    "speed": [{"phase": "accelerate", "to": 10.0, "accel": 5.0}, {"phase": "cruise", "duration": 60}],
    "camera": {"width": 160, "height": 90, "fps": 30},
}
RECORD_S = 10.0
BLOCK_TORCH = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {"torch", "torchvision"}:
            raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
sys.meta_path.insert(0, Block())
from sovkit.tools.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The drive, its dataset, a tiny run and a classifier: made once per test run (the real-time test
    and the others may run in different xdist workers)."""
    root = shared(tmp_path_factory, "online", _make_trained)
    return {"root": root, "log": root / "drive.mcap", "run": root / "run", "clf": root / "clf"}


def _make_trained(root: Path) -> None:
    (root / "drive.yaml").write_text(DRIVE)
    log, ds = root / "drive.mcap", root / "ds"
    _run(["simulate", str(root / "drive.yaml"), "--out", str(log), "--duration", "42", "-q"])
    (root / "align.yaml").write_text(ALIGN)
    _run(["align", str(log), "--out", str(ds), "--length", "256", "--keyframe-every", "1", "--odometry", "rtk",
          "--config", str(root / "align.yaml"), "-q"])  # fmt: skip
    cfg = shortened(Path(str(resources.files("sovkit.vtsyn") / "configs" / "tiny.yaml")), root / "tiny.yaml",
                    {"vae": 3, "condition": 1, "diffusion": 8}, {"sample": {"steps": 10}}, threads=1)  # fmt: skip
    m_tiny = Path(str(resources.files("sovkit.vtsyn.baselines") / "configs" / "tiny.yaml"))
    m_cfg = shortened(m_tiny, root / "models.yaml", {"classifier": 4})
    _run(["train", "all", str(ds), "--config", str(cfg), "--out", str(root / "run"), "-q"])
    _run(["train", "classifier", str(ds), "--config", str(m_cfg), "--out", str(root / "clf"), "-q"])


def read(path: Path) -> dict[str, Any]:
    reader = LogReader(path)
    out: dict[str, Any] = {"count": {}, "predicted": [], "score": [], "score_time": []}
    pred, score = decoder("sov_msgs/msg/TactilePrediction"), decoder("sov_msgs/msg/PredictionScore")
    tire: list[bytes] = []
    raw: list[bytes] = []  # the tire's bytes exactly as read, one chunk a read
    raw_codec = RawChunkCodec("tire_fr")
    out["publish"] = publish = {}
    for ch, m in reader.messages():
        out["count"][ch.topic] = out["count"].get(ch.topic, 0) + 1
        publish.setdefault(ch.topic, []).append(m.publish_time)
        if ch.topic == "/tire/fr/accel":
            tire.append(m.data)
        elif ch.topic == "/tire/fr/raw":
            raw.append(raw_codec.decode(m.data)[1])
        elif ch.topic == "/vtsyn/predicted":
            out["predicted"].append(pred(m.data))
        elif ch.topic == "/vtsyn/score":
            out["score"].append(score(m.data))
            out["score_time"].append(m.log_time)
    meta = reader.contents.metadata
    out["tire_stamps"] = ImuCodec("tire_fr").decode(tire)[0] if tire else np.zeros(0, np.int64)
    out["raw_chunks"] = raw
    out["start_ns"] = int(meta.get("sov_session", {}).get("start_ns", 0))  # the recording's start
    out["summary"] = json.loads(meta["sov_session_summary"]["devices"])
    out["predict"] = json.loads(meta.get("sov_predict", {}).get("counters", "{}"))
    return out


def ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


@pytest.fixture(scope="module")
def predicted(trained: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`sov predict` of the training drive (DDIM 5, with the classifier)."""
    out = tmp_path_factory.mktemp("predicted") / "predicted.mcap"
    args = ["predict", str(trained["log"]), "--run", str(trained["run"]), "--out", str(out), "--steps", "5"]
    assert main([*args, "--classifier", str(trained["clf"]), "-q"]) == 0
    return out


def test_predict_scores_a_logged_drive_with_the_offline_windows(trained: dict[str, Path], predicted: Path) -> None:
    """`sov predict`: every keyframe predicted; each score is freq ssim / RMSE of the prediction against
    the very window `sov align` cuts for that frame; the copy keeps every original message."""
    from sovkit.vtsyn.eval.scores import freq_ssim, squared_error

    out = predicted
    original, copy = read_counts(trained["log"]), read(out)
    assert {t: n for t, n in copy["count"].items() if not t.startswith("/vtsyn/")} == original
    pred = {ns(p.header.stamp): p for p in copy["predicted"]}
    assert len(pred) > 100  # ~2 m keyframes over ~400 m
    assert all(p.steps == 5 and p.sampler == "ddim" and len(p.window) == 3 * 256 for p in pred.values())
    offline = align_log(trained["log"], WindowParams(length=256, odometry="rtk", keyframe_every_m=0))
    real = {row["t0_ns"]: offline.tactile[i] for i, row in enumerate(offline.rows)}
    scores = copy["score"]
    c = copy["predict"]  # the rest have no window: the last ~21 m never crossed, windows over a road change
    no_window = {k.removeprefix("no_window "): n for k, n in c.items() if k.startswith("no_window ")}
    assert len(scores) + sum(no_window.values()) + c["unscored"] == len(pred) and len(scores) > 0.6 * len(pred)
    assert no_window["past_end"] >= 5 and no_window["label_change"] >= 10
    for s in scores:
        t0 = ns(s.header.stamp)
        p = np.asarray(pred[t0].window, np.float32).reshape(3, 256)
        assert s.freq_ssim == pytest.approx(float(freq_ssim(real[t0][None], p[None])[0]), abs=1e-5)
        assert s.rmse == pytest.approx(float(np.sqrt(squared_error(real[t0][None], p[None])[0])), rel=1e-5)
        assert s.predicted_class and s.realised_class
    assert {s.road_type for s in scores} == {"asphalt", "gravel", "muddy"}  # labels from /sim/truth
    # a logged drive: every moving keyframe predicted, none skipped
    assert c["skipped_busy"] == c["skipped_late"] == 0 and c["predictions"] == c["keyframes"] - c["skipped_slow"]
    assert main(["predict", str(trained["log"]), "--run", str(trained["run"]), "--out", str(out)]) == 1  # no overwrite


def read_counts(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    for ch, _ in LogReader(path).messages():
        counts[ch.topic] = counts.get(ch.topic, 0) + 1
    return counts


def test_evaluate_log_reports_the_scores_per_road(trained: dict[str, Path], predicted: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = predicted
    scores = read(out)["score"]
    capsys.readouterr()
    assert main(["evaluate", "--log", str(out), "--json", "--bootstrap", "20"]) == 0
    res = json.loads(capsys.readouterr().out)
    t = res["table2"]
    assert set(t) == {"asphalt", "gravel", "muddy", "all"} and t["all"]["n"] == len(scores)
    assert t["all"]["freq_ssim"]["value"] == pytest.approx(np.mean([s.freq_ssim for s in scores]))
    assert t["all"]["rmse"]["value"] == pytest.approx(np.sqrt(np.mean([s.rmse**2 for s in scores])))
    assert t["all"]["class_agreement"]["value"] == pytest.approx(np.mean([s.classes_agree for s in scores]), abs=1e-5)
    assert sum(t[r]["n"] for r in ("asphalt", "gravel", "muddy")) == len(scores)
    assert main(["evaluate", "--log", str(out), "--bootstrap", "0"]) == 0
    text = capsys.readouterr().out
    assert "freq ssim" in text and "| asphalt |" in text.replace(" asphalt | gravel", " asphalt |")
    assert main(["evaluate", "--log", str(trained["log"])]) == 1  # no scores in a plain log: one-line error
    assert "no /vtsyn/score" in capsys.readouterr().err


def record(tmp: Path, name: str, extra: list[str], *, block_torch: bool = False) -> dict[str, Any]:
    """A `sov fake rig` of LIVE recorded for RECORD_S seconds in real time."""
    scenario, rig = tmp / f"{name}.yaml", tmp / f"{name}-rig.yaml"
    scenario.write_text(yaml.safe_dump(LIVE))
    fake = subprocess.Popen(sov_cmd("fake", "rig", str(scenario), "--rig-out", str(rig), "--lead", "0.2",
                                    "--seconds", "90"), stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    out = tmp / f"{name}.mcap"
    try:
        wait_for(rig, timeout=30.0)
        args = ["record", str(rig), "--out", str(out), "--duration", str(RECORD_S), "-q", *extra]
        cmd = [sys.executable, "-c", BLOCK_TORCH, *args] if block_torch else sov_cmd(*args)
        rec = subprocess.run(cmd, capture_output=True, timeout=120, check=False)
        # 0: complete; 3: a device problem (under another job's busy loop the fake camera, which renders
        # inside the recorder, can drop frames with or without --predict); never 4 (recorder loss)
        assert rec.returncode in (0, 3), rec.stderr.decode() + rec.stdout.decode()
    finally:
        fake.send_signal(signal.SIGTERM)
        fake.communicate(timeout=30)
    return read(out) | {"path": out}


@pytest.mark.realtime
def test_record_predict_on_the_fake_rig_in_real_time(trained: dict[str, Path], tmp_path: Path) -> None:
    """10 m/s (deadline (0.55 + 0.6) / 10 = 115 ms): >= 90 % of keyframes predicted, most in time, scores
    once the wheel crossed, and the device topics as complete as in a recording without --predict
    (which runs with torch unimportable)."""
    plain = record(tmp_path, "plain", [], block_torch=True)
    live = record(
        tmp_path, "live", ["--predict", str(trained["run"]), "--steps", "5", "--classifier", str(trained["clf"])]
    )
    v = live["summary"]["vtsyn"]
    moving = v["keyframes"] - v["skipped_slow"]  # the first keyframes, standing still, have no deadline
    assert moving >= 0.8 * 10.0 * (RECORD_S - 2.0) / 2.0  # ~one per 2 m (the first 2 s accelerate)
    on_time = [p for p in live["predicted"] if p.deadline_met]
    assert v["predictions"] + v["skipped_busy"] + v["skipped_late"] == moving  # each keyframe predicted or skipped
    assert v["deadlines_met"] == len(on_time) == sum(p.latency_ms * 1e6 <= ns(p.deadline) - ns(p.header.stamp)
                                                     for p in live["predicted"])  # fmt: skip
    for p in live["predicted"]:  # never queued: a keyframe waits at most until the next one (200 ms later)
        assert 0 <= p.latency_ms - p.compute_ms < 200.0 + 200.0  # + a host stall (280 ms seen on a loaded CPU)
    if v["compute_ms_median"] <= 45.0:  # the model got its CPU (35 ms idle; x2 with another job's busy loop)
        assert len(live["predicted"]) >= 0.9 * moving and len(on_time) >= 0.9 * moving, f"{v}"
    else:  # an overloaded machine: late keyframes are skipped, one in 6 still tried
        assert len(live["predicted"]) >= moving / 7, f"{v}"
    for p in live["predicted"]:
        assert ns(p.deadline) - ns(p.header.stamp) == pytest.approx(1.15 / p.speed_mps * 1e9, rel=1e-3)
        assert p.deadline_met == (p.latency_ms * 1e6 <= ns(p.deadline) - ns(p.header.stamp))
    assert len(live["score"]) >= 0.5 * len(on_time)  # the last ~(20 m + hold) of the drive is not crossed yet
    for s, t in zip(live["score"], live["score_time"], strict=True):
        assert t > ns(s.t2) > ns(s.t1) > ns(s.header.stamp)  # written after the wheel left the far end
        assert 0.0 <= s.freq_ssim <= 1.0 and s.rmse > 0 and s.predicted_class
    assert v["n all"] == len(live["score"]) and "freq_ssim all" in v
    for log in (plain, live):  # the writer shed nothing; the tire and the GNSS lost nothing
        d = log["summary"]
        assert d["recorder"]["dropped"] == 0 and d["recorder"]["heap_in_use_bytes"] > 0  # and its memory reported
        assert d["tire_fr"]["samples_lost"] == d["tire_fr"]["gaps"] == d["gnss"]["epochs_missed"] == 0
    for log in (plain, live):  # every sample of the 500 Hz tire from before the start (the pty's backlog,
        t = log["tire_stamps"]  # which grows with the time to open: ~1 s plain, more with --predict) to the end
        assert (len(t) - 1) / ((t[-1] - t[0]) / 1e9) == pytest.approx(500.0, rel=2e-3)
        assert t[0] < log["start_ns"] + 0.5e9 and t[-1] > log["start_ns"] + (RECORD_S - 2.5) * 1e9
    # the same messages in the same stretch of each recording (its start + 0.5 s to + 7.5 s, by publish time:
    # the measured time; whole-log counts differ by the backlog before the ports opened, 13 epochs once)
    lo, hi, span = 0.5e9, (RECORD_S - 2.5) * 1e9, RECORD_S - 3.0
    inside = {k: {t: sum(log["start_ns"] + lo <= x < log["start_ns"] + hi for x in log["publish"][t])
                  for t in ("/gnss/velocity", "/tire/fr/accel")}
              for k, log in (("plain", plain), ("live", live))}  # fmt: skip
    for k in ("plain", "live"):
        assert inside[k]["/gnss/velocity"] == pytest.approx(20 * span, abs=1), inside  # 20 Hz receiver
        assert inside[k]["/tire/fr/accel"] == pytest.approx(500 * span, abs=1), inside
    # the raw topic holds every byte read: the chunks parse to exactly the recorded samples, and those read
    # inside the stretch carry its 500 Hz x span samples, up to the chunk at each edge and one frame (how many
    # frames one read picks up depends on the scheduler, so the chunks are not counted: 688 vs 698 once)
    for log in (plain, live):
        parser = FrameV1Parser()
        frames = [parser.feed(c) for c in log["raw_chunks"]]
        per_chunk = [sum(len(f.counts) for f in fs) for fs in frames]
        assert sum(per_chunk) == len(log["tire_stamps"]) and parser.crc_errors == 0
        at = np.asarray(log["publish"]["/tire/fr/raw"]) - log["start_ns"]
        first, after = int(np.searchsorted(at, lo)), int(np.searchsorted(at, hi))
        slack = per_chunk[first] + per_chunk[after] + max(len(f.counts) for fs in frames for f in fs)
        assert abs(sum(per_chunk[first:after]) - 500 * span) <= slack, (sum(per_chunk[first:after]), slack)
    # the fake camera renders on the recorder's CPU (its road textures built at open, before the clock
    # starts): a starved one drops frames, counted; the exposures it accounts for (recorded + counted
    # drops) are the same with and without --predict (301 and 301 under a busy loop since the open fix)
    exposures = {k: log["summary"]["front"]["frames"] + log["summary"]["front"]["frames_dropped"] for k, log in
                 (("plain", plain), ("live", live))}  # fmt: skip
    assert exposures["live"] == pytest.approx(exposures["plain"], rel=0.05)
    assert "/vtsyn/predicted" not in plain["count"]
    again = tmp_path / "again.mcap"  # a recorded drive scored offline: its own predictions replaced
    assert main(["predict", str(live["path"]), "--run", str(trained["run"]), "--out", str(again), "-q"]) == 0
    replayed = read(again)
    assert len(replayed["predicted"]) == replayed["predict"]["predictions"] >= 0.9 * moving


def test_predict_refuses_bad_input_in_one_line(trained: dict[str, Path], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"rig": "t", "devices": {
        "tire": {"kind": "tire-serial", "port": str(tmp_path / "tty"), "wheel": "fr"},
        "front": {"kind": "camera", "backend": "fake", "device": str(tmp_path)}}}))  # fmt: skip
    for args, message in [
        (["record", str(rig), "--predict", str(tmp_path)], "not a vtSyn run"),
        (["record", str(rig), "--predict", str(tmp_path / "missing")], "not a directory"),
        (["record", str(rig), "--predict", str(trained["run"]), "--every-m", "-1"], "--every-m"),
    ]:
        assert main(args) == 1
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    blocked = [sys.executable, "-c", BLOCK_TORCH]  # torch and torchvision unimportable
    out = str(tmp_path / "x.mcap")
    for args in (["record", str(rig), "--predict", str(trained["run"])],
                 ["predict", str(trained["log"]), "--run", str(trained["run"]), "-o", out]):  # fmt: skip
        proc = subprocess.run([*blocked, *args], capture_output=True, text=True, timeout=120, check=False)
        assert proc.returncode == 1, proc.stderr
        assert "sovkit[train]" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
