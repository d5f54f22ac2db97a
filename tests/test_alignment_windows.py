"""Odometry and windows on synthetic drives with a known road: positions, resampling, rejections."""

from __future__ import annotations

import numpy as np
import pytest

from sovkit.alignment.odometry import Odometry, SpeedSign, drift_report, enu_from_wgs84, signed_speed
from sovkit.alignment.windows import WindowCutter, WindowParams, cut_windows, resample, resample_many

T0 = 1_700_000_000_000_000_000
FS = 500.0


def road(x: np.ndarray) -> np.ndarray:
    """A made-up road: the tire's three axes respond to these distance-domain signals."""
    return np.stack(
        [
            np.sin(2 * np.pi * x / 1.3) + 0.3 * np.sin(2 * np.pi * x / 0.37),
            np.cos(2 * np.pi * x / 2.1),
            np.sin(x / 5.0),
        ],
        axis=1,
    )


def drive(speed: np.ndarray, dt: float = 0.05):
    """GNSS speed samples at 20 Hz and tactile samples at 500 Hz of a car following `speed`."""
    t_g = T0 + (np.arange(len(speed)) * dt * 1e9).astype(np.int64)
    odo = Odometry.from_speed(t_g, speed.astype(float))
    t_tac = np.arange(t_g[0], t_g[-1], int(1e9 / FS), dtype=np.int64)
    x = odo.at(t_tac)
    return odo, t_tac, road(x), x


def test_windows_land_on_the_right_road_at_constant_speed() -> None:
    odo, t_tac, vals, _ = drive(np.full(400, 10.0))
    frames = T0 + (np.arange(0, 19.9, 1 / 30) * 1e9).astype(np.int64)
    params = WindowParams(keyframe_every_m=5.0)
    res = cut_windows(odo, t_tac, vals, frames, params, lever_m=0.55)
    assert len(res.windows) >= 20 and res.rejected["past_end"] > 0
    grid = np.arange(params.length) * (19.4 / params.length)
    for w in res.windows:
        start = w.s0_m + 0.55 + 0.6
        truth = road(start + grid).T
        assert w.t1_ns == pytest.approx(T0 + start / 10.0 * 1e9, abs=2e5)
        assert np.corrcoef(w.data[0], truth[0])[0, 1] > 0.99
        assert np.abs(w.data[1] - truth[1]).max() < 0.02
        assert w.speed_mps == pytest.approx(10.0)


@pytest.mark.parametrize("speed", [1.5, 5.0, 20.0])
def test_resampling_is_faithful_from_slow_to_fast(speed: float) -> None:
    odo, t_tac, vals, _ = drive(np.full(int(60 / 0.05), speed))
    frames = np.array([T0 + int(2e9)])
    res = cut_windows(odo, t_tac, vals, frames, WindowParams(keyframe_every_m=0))
    (w,) = res.windows
    start = w.s0_m + 0.6
    truth = road(start + np.arange(1024) * (19.4 / 1024)).T
    for c in range(3):
        assert np.corrcoef(w.data[c], truth[c])[0, 1] > 0.98


def test_slow_drive_low_passes_before_decimating() -> None:
    x = np.linspace(0, 19.4, 40_000)  # 0.5 mm spacing: far denser than the 19 mm grid
    hf = np.sin(2 * np.pi * x / 0.02)  # 2 cm wavelength, above the grid's Nyquist (3.8 cm)
    lf = np.sin(2 * np.pi * x / 3.0)
    out = resample(x, np.stack([lf + hf, lf], axis=1), 1024, 19.4)
    assert np.abs(out[0] - out[1]).max() < 0.05  # the 2 cm content was removed, not aliased
    naive = np.interp(np.arange(1024) * 19.4 / 1024, x, lf + hf)
    assert np.abs(naive - out[1]).max() > 0.5  # what plain interpolation would have done


def test_standstill_and_reversing_form_no_windows() -> None:
    speed = np.concatenate(
        [np.full(100, 8.0), np.linspace(8, 0, 40), np.zeros(60), np.full(100, 3.0), np.zeros(20), np.full(200, 8.0)]
    )
    course = np.concatenate([np.full(200, 90.0), np.full(100, 270.0), np.full(20, 270.0), np.full(200, 90.0)])
    v = signed_speed(speed, course)
    assert (v[200:300] < 0).all() and (v[330:] > 0).all() and (v[:100] > 0).all()
    t_g = T0 + (np.arange(len(speed)) * 0.05e9).astype(np.int64)
    odo = Odometry.from_speed(t_g, speed, course)
    assert odo.s_m[300] < odo.s_m[200]  # distance goes back while reversing
    t_tac = np.arange(t_g[0], t_g[-1], int(2e6), dtype=np.int64)
    frames = T0 + (np.arange(0, 26, 0.5) * 1e9).astype(np.int64)
    res = cut_windows(odo, t_tac, np.zeros((len(t_tac), 3)), frames, WindowParams(keyframe_every_m=0))
    assert res.rejected["not_forward"] > 10
    for w in res.windows:  # accepted ones never span the stop or the reversal
        assert w.t2_ns < t_g[140] or w.t0_ns > t_g[320]


def test_gnss_outage_tactile_gap_fix_quality_and_label_change() -> None:
    odo, t_tac, vals, _ = drive(np.full(1200, 10.0))
    frames = T0 + (np.arange(0, 55, 1.0) * 1e9).astype(np.int64)
    # GNSS outage 10..11 s
    keep = (odo.t_ns < T0 + 10e9) | (odo.t_ns > T0 + 11e9)
    odo_gap = Odometry(odo.t_ns[keep], odo.s_m[keep], odo.v_mps[keep])
    # tactile gap 20..20.1 s
    tk = (t_tac < T0 + 20e9) | (t_tac > T0 + 20.1e9)
    qt = odo.t_ns
    q = np.where((qt > T0 + 30e9) & (qt < T0 + 31e9), 5, 4)
    labels = lambda ts: ["asphalt" if t < T0 + 40e9 else "gravel" for t in ts]  # noqa: E731
    p = WindowParams(keyframe_every_m=0)
    res = cut_windows(odo_gap, t_tac[tk], vals[tk], frames, p, quality_t_ns=qt, quality=q, labels_at=labels)
    r = res.rejected
    # windows span [t0, t0 + 2.06 s]
    assert r["gnss_gap"] == 4  # t0 = 8, 9, 10 reach into the 10..11 s outage; at 11 s(t0) spans it
    assert r["tactile_gap"] == 3  # t0 = 18, 19, 20: [t1, t2] touches 20.0 .. 20.1 s
    assert r["fix_quality"] == 2  # t0 = 29, 30: RTK float inside 30..31 s
    accepted = sorted(round((frames[k] - T0) / 1e9) for k in res.keyframes)
    assert accepted[:8] == list(range(8)) and 12 in accepted and 31 in accepted and 40 in accepted
    assert r["label_change"] == 2  # t0 at 38, 39 s see gravel by t2
    p_float = WindowParams(keyframe_every_m=0, fix="rtk-float")
    res2 = cut_windows(odo_gap, t_tac[tk], vals[tk], frames, p_float, quality_t_ns=qt, quality=q)
    assert res2.rejected["fix_quality"] == 0


def test_position_odometry_cross_checks_speed() -> None:
    t = T0 + (np.arange(2000) * 0.05e9).astype(np.int64)
    speed = 10 + 2 * np.sin(np.arange(2000) / 100)
    odo = Odometry.from_speed(t, speed)
    heading = np.radians(30.0)
    east, north = odo.s_m * np.sin(heading), odo.s_m * np.cos(heading)
    lat0, lon0 = 31.0, 121.0
    lat = lat0 + north / 111_320.0
    lon = lon0 + east / (111_320.0 * np.cos(np.radians(lat0)))
    enu = enu_from_wgs84(lat, lon, np.zeros_like(lat))
    assert np.hypot(enu[-1, 0] - east[-1], enu[-1, 1] - north[-1]) < 0.01 * odo.s_m[-1]
    rep = drift_report(odo, Odometry.from_positions(t, enu))
    assert abs(rep["end_diff_percent"]) < 1.0


def test_batched_resampling_equals_one_window_at_a_time() -> None:
    """The dataset stays what the per-window code made: resample_many (and cut_windows, which uses
    it) against resample one window at a time, over speeds that need q = 1..10, windows whose
    samples stop short of the grid (the odd extension) and a single-window batch. Only float64
    rounding may differ (each window's distances are shifted to its own stretch of one axis, and
    the FIR sums run in another order), so 1e-9 of the window's peak: float32 storage rounds at
    6e-8 of it, so the stored windows agree to a float32 step (measured on the 10-minute bench
    drive: 99.975 % of values bit-identical, the rest one float32 step apart)."""
    rng = np.random.default_rng(3)
    span, length = 19.4, 256
    us, vals, bounds = [], [], [0]
    for speed in (0.9, 1.5, 3.0, 5.0, 9.0, 20.0, 40.0):
        for start, stop in ((-0.3, span + 0.3), (0.4, span - 2.0)):  # margins, and samples short of the grid
            u = np.arange(start, stop, speed / FS) + rng.uniform(0, 1e-3)
            us.append(u)
            vals.append(road(u) + 0.1 * rng.standard_normal((len(u), 3)))
            bounds.append(bounds[-1] + len(u))
    u_all, v_all, b = np.concatenate(us), np.concatenate(vals), np.asarray(bounds)
    many = resample_many(u_all, v_all, b, length, span)
    one = [resample(u, v, length, span) for u, v in zip(us, vals, strict=True)]
    for w, ref in enumerate(one):
        assert np.abs(many[w] - ref).max() <= 1e-9 * np.abs(ref).max(), w
    assert np.array_equal(resample_many(us[0], vals[0], np.array([0, len(us[0])]), length, span)[0], many[0])
    # cut_windows over a drive with slow and fast stretches: each window as resample alone makes it
    odo, t_tac, values, _ = drive(np.concatenate([np.full(400, 2.0), np.linspace(2.0, 25.0, 400), np.full(200, 25.0)]))
    frames = T0 + (np.arange(0, 45, 1 / 30) * 1e9).astype(np.int64)
    res = cut_windows(odo, t_tac, values, frames, WindowParams(keyframe_every_m=3.0))
    assert len(res.windows) > 50
    for win in res.windows:
        a = win.s0_m + 0.6
        m1 = odo.times_at(np.array([a - 0.3]), np.array([win.t0_ns]))[0]
        m2 = odo.times_at(np.array([a + span + 0.3]), np.array([win.t1_ns]))[0]
        k1 = max(int(np.searchsorted(t_tac, min(m1, win.t1_ns) if m1 >= 0 else win.t1_ns)) - 1, 0)
        k2 = int(np.searchsorted(t_tac, max(m2, win.t2_ns) if m2 >= 0 else win.t2_ns, side="right")) + 1
        ref = resample(odo.at(t_tac[k1:k2]) - a, values[k1:k2], 1024, span).astype(np.float32)
        assert np.abs(win.data - ref).max() <= 2 * np.spacing(np.abs(ref).max(), dtype=np.float32)


@pytest.mark.parametrize("length", [128, 100])  # 100: no multiple of the FIR's block (padded)
def test_resample_many_reads_rows_as_a_gather_would(length: int) -> None:
    """``rows=`` (the samples' rows in a bigger array) gives bit for bit what gathering them first gives,
    over q = 1..4, windows whose samples stop short of the grid on either side, and a two-sample one;
    each window as :func:`resample` alone makes it (the direct FIR sums) up to float64 rounding."""
    rng = np.random.default_rng(5)
    span = 19.4
    values = rng.standard_normal((40_000, 3))
    us, rows, bounds, start = [], [], [0], 0
    for speed, lo, hi in ((9.0, -0.3, span + 0.3), (3.0, 0.5, span + 0.3), (1.2, -0.3, span - 1.0), (20.0, 2.0, 9.0)):
        u = np.arange(lo, hi, speed / FS) + rng.uniform(0, 1e-3)
        us.append(u)
        rows.append(start + np.arange(len(u)))
        start += len(u) // 2  # neighbouring windows share samples, as keyframes' windows do
        bounds.append(bounds[-1] + len(u))
    us.append(np.array([0.1, 5.0]))
    rows.append(np.array([7, 8]))
    bounds.append(bounds[-1] + 2)
    u_all, take, b = np.concatenate(us), np.concatenate(rows), np.asarray(bounds)
    many = resample_many(u_all, values, b, length, span, rows=take)
    assert np.array_equal(many, resample_many(u_all, values[take], b, length, span))
    assert np.array_equal(many, resample_many(u_all, np.asfortranarray(values), b, length, span, rows=take))
    for w in range(len(us)):
        ref = resample(us[w], values[rows[w]], length, span)
        assert np.abs(many[w] - ref).max() <= 1e-9 * max(np.abs(ref).max(), 1.0), w


def test_cutter_in_chunks_makes_what_one_cut_makes() -> None:
    """A log cut chunk by chunk (the log-wide part computed once) against one cut of all keyframes:
    a drive with a standstill, GNSS outages (one bridged), a tactile gap, a float fix, a label change
    and keyframes up to its ends. Same reasons, rows and (to a float32 step) data."""
    speed = np.concatenate([np.full(300, 9.0), np.linspace(9, 0, 40), np.zeros(40), np.linspace(0, 14, 60)])
    odo, t_tac, vals, _ = drive(np.concatenate([speed, np.full(500, 14.0), np.linspace(14, 2, 200)]))
    keep = ((odo.t_ns < T0 + 35e9) | (odo.t_ns > T0 + 35.6e9)) & ((odo.t_ns < T0 + 45e9) | (odo.t_ns > T0 + 45.6e9))
    odo_gap = Odometry(odo.t_ns[keep], odo.s_m[keep], odo.v_mps[keep])
    tk = (t_tac < T0 + 8e9) | (t_tac > T0 + 8.1e9)
    qt = odo.t_ns
    q = np.where((qt > T0 + 30e9) & (qt < T0 + 30.5e9), 5, 4)
    labels = lambda ts: [("asphalt", "day") if t < T0 + 40e9 else ("gravel", "day") for t in ts]  # noqa: E731
    frames = T0 + (np.arange(0, 67, 1 / 30) * 1e9).astype(np.int64)
    kw = {"quality_t_ns": qt, "quality": q, "labels_at": labels, "bridged": [(int(T0 + 34.9e9), int(T0 + 35.7e9))]}
    params = WindowParams(keyframe_every_m=2.0)
    whole = cut_windows(odo_gap, t_tac[tk], vals[tk], frames, params, label="fused", **kw)
    assert {"not_forward", "gnss_gap", "tactile_gap", "fix_quality", "label_change", "past_end"} <= set(whole.rejected)
    assert {w.odometry for w in whole.windows} == {"fused", "wheel"}
    cutter = WindowCutter(odo_gap, t_tac[tk], vals[tk], frames, params, label="fused", **kw)
    keys = np.flatnonzero(np.isin(np.arange(len(frames)), list(whole.reasons) + whole.keyframes))
    parts = [cutter.cut(keys[i : i + 7]) for i in range(0, len(keys), 7)]
    assert [r for p in parts for r in p.reasons.items()] == sorted(whole.reasons.items())
    assert [k for p in parts for k in p.keyframes] == whole.keyframes
    mine = [w for p in parts for w in p.windows]
    assert [(w.t0_ns, w.t1_ns, w.t2_ns, w.samples, w.odometry) for w in mine] == [
        (w.t0_ns, w.t1_ns, w.t2_ns, w.samples, w.odometry) for w in whole.windows
    ]
    data = np.concatenate([p.data for p in parts if p.data is not None])
    assert whole.data is not None and data.shape == whole.data.shape
    assert all(np.shares_memory(w.data, whole.data) for w in whole.windows)
    assert np.abs(data - whole.data).max() <= 2 * np.spacing(np.abs(whole.data).max(), dtype=np.float32)


def _signs_one_by_one(walk: SpeedSign, speed: np.ndarray, course: np.ndarray) -> np.ndarray:
    """The direction walk sample by sample (the reference :meth:`SpeedSign.signs` is checked against)."""
    sign = np.ones_like(speed)
    for i, (v, c) in enumerate(zip(speed.tolist(), course.tolist(), strict=True)):
        if v < walk.moving or not np.isfinite(c):
            walk.stopped = True
            sign[i] = -1.0 if walk.reversing else 1.0
            continue
        if walk.heading is None:
            walk.heading = c
        diff = abs((c - (walk.heading + (180.0 if walk.reversing else 0.0)) + 180.0) % 360.0 - 180.0)
        if walk.stopped and diff > walk.reverse_angle_deg:
            walk.reversing = not walk.reversing
        walk.stopped = False
        walk.heading = (c + 180.0) % 360.0 if walk.reversing else c
        sign[i] = -1.0 if walk.reversing else 1.0
    return sign


def test_speed_sign_run_by_run_is_the_sample_by_sample_walk() -> None:
    """Stops, missing courses, reversals and turns, fed whole and in pieces (a live stream)."""
    rng = np.random.default_rng(11)
    flips = 0
    for _ in range(400):
        n = int(rng.integers(0, 50))
        speed = rng.choice([0.0, 0.1, 0.299, 0.3, 1.0, 6.0], n)
        course = rng.choice([0.0, 15.0, 90.0, 179.0, 181.0, 270.0, 345.0, np.nan], n)
        mine, ref = SpeedSign(), SpeedSign()
        for piece in np.array_split(np.arange(n), int(rng.integers(1, 5))):
            got, want = mine.signs(speed[piece], course[piece]), _signs_one_by_one(ref, speed[piece], course[piece])
            assert np.array_equal(got, want)
            assert (mine.heading, mine.reversing, mine.stopped) == (ref.heading, ref.reversing, ref.stopped)
        flips += int(ref.reversing)
    assert flips > 50
