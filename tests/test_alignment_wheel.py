"""Wheel odometry against /sim/truth: accuracy at low speed, GNSS outages bridged, fallback to RTK."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from sovkit.alignment.dataset import PairedDataset, SplitParams
from sovkit.alignment.pipeline import LogAligner, align_log
from sovkit.alignment.runner import align_logs
from sovkit.alignment.wheel import _highpass, revolutions
from sovkit.alignment.windows import WindowParams
from sovkit.sim.accuracy import evaluate
from tests.conftest import simulate_text, sov_cmd

pytestmark = pytest.mark.timeout(900)  # simulated drives and the packaged default drive: minutes on a busy machine

DRIVE = """
scenario: wheel-{name}
seed: {seed}
route:
  - {{road: {road}, length: 3000, lighting: day}}
speed:
  - {{phase: accelerate, to: {v}, accel: 2.0}}
  - {{phase: cruise, distance: 2500}}
{extra}
camera: {{width: 64, height: 36, fps: 30}}
"""
OUTAGE = (8.0, 28.0)  # scenario seconds without any GNSS fix (a 20 s tunnel)


@pytest.fixture(scope="module")
def wheel_drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("wheel")

    def sim(name: str, seconds: float, v: float = 5.0, seed: int = 61, extra: str = "") -> Path:
        text = DRIVE.format(name=name, seed=seed, v=v, extra=extra, road="asphalt")
        return simulate_text(tmp, name, text, seconds)

    a, b = OUTAGE
    tunnel = f"gnss: {{quality: [{{start: {a}, end: {b}, fix: none}}]}}"
    return {
        "v5": sim("v5", 34.0),
        "outage": sim("outage", 36.0, v=8.0, seed=62, extra=tunnel),
        "knuckle": sim("knuckle", 12.0, v=8.0, seed=63, extra="tires: [{wheel: fr, device: tire_fr, mount: knuckle}]"),
        "saturated": sim(
            "saturated", 12.0, v=8.0, seed=64, extra="tires: [{wheel: fr, device: tire_fr, full_scale_g: 0.5}]"
        ),
    }


def test_fused_odometry_beats_rtk_at_5_mps(wheel_drives: dict[str, Path]) -> None:
    rtk = evaluate(wheel_drives["v5"], WindowParams(odometry="rtk"))
    fused = evaluate(wheel_drives["v5"], WindowParams(odometry="fused"))
    assert fused["windows"] >= rtk["windows"] > 40
    assert fused["odometry"] == {"fused": fused["windows"]}
    # measured: RTK 0.92/0.95/0.96, fused 0.992/0.995/0.996; the target is 0.95
    assert min(fused["corr_mean"]) > 0.97 and min(rtk["corr_mean"]) < min(fused["corr_mean"])
    assert fused["start_mae_m"] <= rtk["start_mae_m"] and fused["end_mae_m"] <= rtk["end_mae_m"]
    assert fused["end_max_m"] < 0.01


def test_a_20_s_outage_is_bridged_by_the_wheel(wheel_drives: dict[str, Path]) -> None:
    log = wheel_drives["outage"]
    fused = evaluate(log, WindowParams(odometry="fused"))
    rtk = evaluate(log, WindowParams(odometry="rtk"))
    aligner = LogAligner(log, WindowParams(odometry="fused"))
    t_start = int(aligner.streams.tactile_t[0])  # ~ scenario t = 0 (the first sample)
    window_s = 20.55 / 8.0  # lever arm + d_far at 8 m/s
    a, b = OUTAGE[0], OUTAGE[1] - window_s
    frames = (aligner.streams.frame_t[aligner.keys] - t_start) / 1e9
    inside = int(np.sum((frames >= a) & (frames < b)))
    pw = fused["per_window"]
    t0 = (np.array(pw["t0_ns"]) - t_start) / 1e9
    kept = (t0 >= a) & (t0 < b)
    assert inside > 50
    assert kept.sum() >= 0.9 * inside  # the target
    assert all(pw["odometry"][i] == "wheel" for i in np.flatnonzero(kept))
    assert np.abs(np.array(pw["end_err_m"])[kept]).max() < 0.05  # the target; measured 22 mm at most
    assert rtk["rejected"]["gnss_gap"] + rtk["rejected"].get("fix_quality", 0) >= inside  # RTK alone loses them
    short = evaluate(log, WindowParams(odometry="fused", max_bridge_s=10.0))  # longer than allowed: rejected
    t_short = (np.array(short["per_window"]["t0_ns"]) - t_start) / 1e9
    assert not np.any((t_short >= a) & (t_short < b))
    assert short["rejected"]["gnss_gap"] + short["rejected"].get("fix_quality", 0) >= inside


@pytest.mark.parametrize(("drive", "why"), [("knuckle", "no wheel phase"), ("saturated", "saturated")])
def test_a_tire_signal_without_phase_falls_back_to_rtk(
    wheel_drives: dict[str, Path], tmp_path: Path, drive: str, why: str
) -> None:
    pairs = align_log(wheel_drives[drive], WindowParams())
    assert pairs.rows and {r["odometry"] for r in pairs.rows} == {"rtk"}
    assert pairs.odometry["mode"] == "rtk" and why in pairs.odometry["fallback"]
    align_logs([wheel_drives[drive]], tmp_path / "ds", WindowParams(), SplitParams())
    (source,) = PairedDataset(tmp_path / "ds").manifest["sources"].values()
    assert why in source["odometry"]["fallback"]  # the reason is in the manifest


def test_revolution_counting_spans_a_missed_pulse_and_breaks_on_nonsense() -> None:
    t = np.arange(40) * 0.2e9
    missed = np.delete(t, 17)
    count, seg = revolutions(missed)
    assert seg.max() == 0 and count[-1] == 39 and count[17] == 18
    noise = np.sort(np.random.default_rng(1).uniform(0, 8e9, 40))
    _, seg = revolutions(noise)
    assert seg.max() > 10


ISO_GD = {"asphalt": 16, "cement": 32, "brick": 64, "dirt": 256, "gravel": 1024, "muddy": 2048}  # 1e-6 m³


def test_highpass_band_by_band_is_the_full_filter_per_band() -> None:
    """Each band's moving mean over a prefix of the signal (reaching its last sample) and written to
    its samples only: bit for bit what filtering the whole signal per band and masking gives."""
    rng = np.random.default_rng(8)
    n = 20_000
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 2_000_000
    x = np.cumsum(rng.standard_normal(n)) + 9.81 * np.sin(np.arange(n) / 50)
    v = np.clip(np.concatenate([np.linspace(0.5, 30, n // 2), rng.uniform(2, 12, n - n // 2)]), 0.8, 60)
    v[: n // 10] = 0.8  # the widest band used only near the start
    from scipy.ndimage import uniform_filter1d

    w = np.clip(np.round(1.9 / v / 0.002 / 6.0), 3, 301).astype(np.int64)
    bands = np.unique(np.round(np.geomspace(3, 301, 40)).astype(np.int64))
    idx = np.clip(np.searchsorted(bands, w), 0, len(bands) - 1)
    ref = np.empty(n)
    for i in np.unique(idx).tolist():
        ref[idx == i] = (x - uniform_filter1d(x, int(bands[i]), mode="nearest"))[idx == i]
    assert len(np.unique(idx)) > 20
    assert np.array_equal(_highpass(x, t, v), ref)
    strided = np.stack([x, x], axis=1)[:, 1]
    assert np.array_equal(_highpass(strided, t, v), ref)


def test_the_road_channel_ranks_roads_by_iso_class_on_the_default_drive(tmp_path: Path) -> None:
    """The packaged drive takes asphalt at 12 m/s and mud at 4: raw windows rank by speed, inversely."""
    from scipy.stats import spearmanr

    from sovkit.alignment.road import roughness

    out = tmp_path / "default.mcap"
    proc = subprocess.run(
        sov_cmd("simulate", "--out", str(out), "--width", "64", "--height", "36", "-q"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    ds = tmp_path / "ds"
    align_logs([out], ds, WindowParams(channels="both"), SplitParams())
    paired = PairedDataset(ds)
    assert paired.road is not None and paired.road.shape == paired.tactile.shape
    (source,) = paired.manifest["sources"].values()
    assert source["odometry"]["road"] == "wheel-synchronous average removed"
    rough: dict[str, list[float]] = {}
    rms: dict[str, list[float]] = {}
    for i, row in enumerate(paired.rows):
        rough.setdefault(row["road_type"], []).append(roughness(paired.road[i], row["speed_mps"]))
        rms.setdefault(row["road_type"], []).append(float(np.std(paired.tactile[i][0])))
    roads = sorted(rough)
    assert set(roads) == set(ISO_GD)
    gd = [ISO_GD[r] for r in roads]
    road_rho = spearmanr(gd, [np.median(rough[r]) for r in roads]).statistic
    raw_rho = spearmanr(gd, [np.median(rms[r]) for r in roads]).statistic
    assert road_rho >= 0.8  # measured 0.94
    assert raw_rho < -0.5  # measured -0.89: the raw windows rank by speed
    item = paired[0]
    assert item["road"].shape == (3, 1024)
    # the wheel-synchronous part (centripetal level, gravity, patch pulse) is gone: far less energy
    assert np.median([np.std(paired.road[i][0]) for i in range(len(paired))]) < 0.3 * np.median(
        [np.std(paired.tactile[i][0]) for i in range(len(paired))]
    )
