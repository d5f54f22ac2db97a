"""``sov plot``: PNGs of one log a person reads at a glance.

Tactile time series and spectrogram per axis, GNSS speed and fix quality, the ENU track
coloured by fix quality and by road label, camera frame intervals and drops, and the clock
offset (receive time minus stamp) per device. Read with the chunk-level reader; matplotlib
(Agg) is imported by :func:`plot_log` only.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.mcap_fast import FastLog, TopicArrays, read_topics
from sovkit.alignment.odometry import enu_from_wgs84
from sovkit.alignment.streams import STREAM_TOPICS, label_series, quality_series, stream_fields, topic_fields
from sovkit.errors import LogFormatError
from sovkit.schemas.cdr_layout import stamp_ns

F64 = npt.NDArray[np.float64]
AXES = ("radial", "tangential", "lateral")
QUALITY_NAMES = {
    0: "invalid",
    1: "GPS",
    2: "DGPS",
    3: "PPS",
    4: "RTK fixed",
    5: "RTK float",
    6: "dead reck.",
    7: "manual",
}
QUALITY_COLORS = {0: "#000000", 1: "#d62728", 2: "#ff7f0e", 3: "#9467bd", 4: "#2ca02c", 5: "#1f77b4", 6: "#8c564b"}
MAX_POINTS = 20_000  # line plots above this many samples draw a min/max envelope per bucket


def _t0(log: FastLog) -> int:
    starts = [int(a.publish_time.min()) for a in log.topics.values() if len(a)]
    if not starts:
        raise LogFormatError("no messages to plot")
    return min(starts)


def _envelope(t: F64, y: F64) -> tuple[F64, F64, F64]:
    """(t, low, high) per bucket so a long drive draws in constant time; exact for short ones."""
    if len(y) <= MAX_POINTS:
        return t, y, y
    k = len(y) // (MAX_POINTS // 2)
    n = len(y) // k * k
    tb, yb = t[:n].reshape(-1, k), y[:n].reshape(-1, k)
    return tb[:, 0], yb.min(axis=1), yb.max(axis=1)


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def _plot_tactile(plt: Any, wheel: str, arr: TopicArrays, t0: int, out: Path) -> list[Path]:
    tac = topic_fields(arr)
    t = stamp_ns(tac)
    order = np.argsort(t, kind="stable")
    t = t[order]
    acc = np.stack([tac[f"linear_acceleration.{c}"] for c in "xyz"], axis=1)[order]
    ts = (t - t0) / 1e9
    rate = (len(t) - 1) / max((t[-1] - t[0]) / 1e9, 1e-9) if len(t) > 1 else 1.0
    fig, axes = plt.subplots(3, 1, figsize=(12, 7), sharex=True)
    for i, ax in enumerate(axes):
        te, lo, hi = _envelope(ts, acc[:, i])
        if lo is hi:
            ax.plot(te, lo, lw=0.5, color=f"C{i}")
        else:
            ax.fill_between(te, lo, hi, lw=0, color=f"C{i}")
        ax.set_ylabel(f"{AXES[i]}\nm/s²")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"tire {wheel}: acceleration ({len(t)} samples, {rate:.1f} Hz)")
    axes[-1].set_xlabel("time since log start [s]")
    paths = [_save(fig, out / f"tactile_{wheel}.png")]
    fig, axes = plt.subplots(3, 1, figsize=(12, 7), sharex=True)
    nfft = 256 if len(t) >= 512 else max(16, 1 << int(np.log2(max(len(t), 2)) - 1))
    for i, ax in enumerate(axes):
        if len(t) >= 2 * nfft:
            _, _, _, im = ax.specgram(
                acc[:, i] - acc[:, i].mean(),
                NFFT=nfft,
                Fs=rate,
                noverlap=nfft // 2,
                xextent=(ts[0], ts[-1]),
                cmap="magma",
            )
            fig.colorbar(im, ax=ax, label="dB (m/s²)²/Hz")
        else:
            ax.text(0.5, 0.5, "too few samples for a spectrogram", ha="center", transform=ax.transAxes)
        ax.set_ylabel(f"{AXES[i]}\nHz")
    axes[0].set_title(f"tire {wheel}: spectrogram per axis (NFFT {nfft}, {rate:.1f} Hz)")
    axes[-1].set_xlabel("time since log start [s]")
    paths.append(_save(fig, out / f"tactile_{wheel}_spectrogram.png"))
    return paths


def _plot_gnss(plt: Any, log: FastLog, t0: int, out: Path) -> list[Path]:
    vel = log.topics.get("/gnss/velocity")
    qt, q = quality_series(log)
    if (vel is None or not len(vel)) and not len(q):
        return []
    fig, (ax_v, ax_q) = plt.subplots(2, 1, figsize=(12, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    if vel is not None and len(vel):
        v = topic_fields(vel)
        speed = np.hypot(v["twist.twist.linear.x"], v["twist.twist.linear.y"])
        ax_v.plot((stamp_ns(v) - t0) / 1e9, speed * 3.6, lw=1)
    ax_v.set_ylabel("speed [km/h]")
    ax_v.set_title("GNSS speed over ground and fix quality")
    ax_v.grid(alpha=0.3)
    if len(q):
        ax_q.step((qt - t0) / 1e9, q, where="post", color="k", lw=1)
        ax_q.scatter((qt - t0) / 1e9, q, c=[QUALITY_COLORS.get(int(x), "#7f7f7f") for x in q], s=6, zorder=3)
    levels = sorted({0, 1, 4, 5, *map(int, q)})
    ax_q.set_yticks(levels, [QUALITY_NAMES.get(k, str(k)) for k in levels])
    ax_q.set_ylabel("fix")
    ax_q.set_xlabel("time since log start [s]")
    ax_q.grid(alpha=0.3)
    return [_save(fig, out / "gnss.png")]


def _plot_track(plt: Any, log: FastLog, out: Path) -> list[Path]:
    fix = log.topics.get("/gnss/fix")
    if fix is None or not len(fix):
        return []
    fx = topic_fields(fix)
    ok = np.isfinite(fx["latitude"]) & (fx["status.status"] >= 0)
    if not ok.any():
        return []
    t = stamp_ns(fx)[ok]
    enu = enu_from_wgs84(fx["latitude"][ok], fx["longitude"][ok], fx["altitude"][ok])
    qt, q = quality_series(log)
    q_at = q[np.clip(np.searchsorted(qt, t, side="right") - 1, 0, None)] if len(q) else np.zeros(len(t), int)
    label_t, labels = label_series(log)
    fig, (ax_q, ax_l) = plt.subplots(1, 2, figsize=(14, 6.5))
    for k in sorted(set(q_at.tolist())):
        m = q_at == k
        ax_q.scatter(enu[m, 0], enu[m, 1], s=4, color=QUALITY_COLORS.get(k, "#7f7f7f"), label=QUALITY_NAMES.get(k, k))
    ax_q.set_title("track coloured by fix quality")
    roads = [""] * len(t)
    if labels:
        idx = np.searchsorted(label_t, t, side="right") - 1
        roads = [labels[i][0] if i >= 0 else "" for i in idx.tolist()]
    names = sorted(set(roads))
    cmap = plt.get_cmap("tab10")
    road_arr = np.asarray(roads)
    for j, name in enumerate(names):
        m = road_arr == name
        ax_l.scatter(enu[m, 0], enu[m, 1], s=4, color=cmap(j % 10), label=name or "(no label)")
    ax_l.set_title("track coloured by road label")
    for ax in (ax_q, ax_l):
        ax.scatter(enu[:1, 0], enu[:1, 1], marker="^", s=80, color="k", zorder=4, label="start")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.grid(alpha=0.3)
        for handle in ax.legend(loc="best", fontsize=8).legend_handles:
            handle.set_sizes([30])  # type: ignore[union-attr]
    return [_save(fig, out / "track.png")]


def _plot_camera(plt: Any, name: str, arr: TopicArrays, t0: int, out: Path, *, fps: float | None) -> list[Path]:
    if len(arr) < 2:
        return []
    t = np.sort(arr.publish_time)
    dt_ms = np.diff(t) / 1e6
    nominal = 1000.0 / fps if fps else float(np.median(dt_ms))
    seq = arr.sequence.astype(np.int64)
    jumps = np.diff(seq)
    lost = int(np.clip(jumps - 1, 0, None).sum())
    late = dt_ms > 1.5 * nominal
    fig, (ax_t, ax_h) = plt.subplots(1, 2, figsize=(14, 5), gridspec_kw={"width_ratios": [3, 1]})
    ts = (t[1:] - t0) / 1e9
    recv_ms = np.diff(np.sort(arr.log_time)) / 1e6
    ax_t.plot(ts, recv_ms, lw=0.5, color="0.7", label="receive interval")
    ax_t.plot(ts, dt_ms, lw=0.8, color="C0", label="stamp interval")
    ax_t.axhline(nominal, color="k", ls="--", lw=0.8, label=f"nominal {nominal:.1f} ms")
    if late.any():
        ax_t.scatter(ts[late], dt_ms[late], color="r", s=12, zorder=3, label=f"> 1.5 x nominal ({int(late.sum())})")
    gap_at = (arr.publish_time[1:][jumps > 1] - t0) / 1e9
    for x in gap_at[:200]:
        ax_t.axvline(x, color="r", alpha=0.3, lw=0.8)
    ax_t.set_title(f"camera {name}: frame intervals, {len(t)} frames, {lost} lost by sequence")
    ax_t.set_xlabel("time since log start [s]")
    ax_t.set_ylabel("interval [ms]")
    top = max(2.2 * nominal, float(dt_ms.max()) * 1.05)
    ax_t.set_ylim(0, top)
    ax_t.grid(alpha=0.3)
    ax_t.legend(loc="upper right", fontsize=8)
    ax_h.hist(dt_ms, bins=60, range=(0, top), color="C0")
    ax_h.set_yscale("log")
    ax_h.set_xlabel("interval [ms]")
    ax_h.set_ylabel("frames")
    ax_h.set_title("interval histogram")
    return [_save(fig, out / f"camera_{name}.png")]


def _plot_clock(plt: Any, main_topics: dict[str, TopicArrays], t0: int, out: Path) -> list[Path]:
    if not main_topics:
        return []
    fig, axes = plt.subplots(len(main_topics), 1, figsize=(12, 2.6 * len(main_topics) + 0.6), squeeze=False)
    for ax, (device, arr) in zip(axes[:, 0], main_topics.items(), strict=True):
        lat_ms = (arr.log_time - arr.publish_time) / 1e6
        ts = (arr.log_time - t0) / 1e9
        te, lo, hi = _envelope(ts, lat_ms)
        ax.plot(te, hi, lw=0.5, color="C0", alpha=0.6, label="receive - stamp")
        if lo is not hi:
            ax.plot(te, lo, lw=0.5, color="C0", alpha=0.6)
        sec = np.floor(ts).astype(np.int64)
        if len(sec):
            uniq, first = np.unique(sec, return_index=True)
            mins = np.minimum.reduceat(lat_ms, first) if len(lat_ms) else lat_ms
            ax.plot(uniq + 0.5, mins, color="C3", lw=1.2, label="per-second minimum")
        ax.set_title(f"{device} ({arr.topic}): median {np.median(lat_ms):.2f} ms, min {lat_ms.min():.2f} ms")
        ax.set_ylabel("ms")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("receive time since log start [s]")
    fig.suptitle("clock offset: receive time minus stamp, per device")
    return [_save(fig, out / "clock.png")]


def _devices(log: FastLog) -> dict[str, dict[str, Any]]:
    session = log.metadata.get("sov_session", {})
    return dict(json.loads(session.get("devices", "{}") or "{}"))


def _main_topics(log: FastLog) -> dict[str, TopicArrays]:
    """The main topic of each device (per topic for a log without a session)."""
    out: dict[str, TopicArrays] = {}
    for name, cfg in _devices(log).items():
        kind = str(cfg.get("kind", ""))
        topic = (
            f"/tire/{cfg.get('wheel')}/accel"
            if kind.startswith("tire")
            else f"{cfg.get('topic_prefix', '/gnss')}/fix"
            if kind == "nmea-serial"
            else f"/camera/{name}/image/compressed"
            if kind == "camera"
            else ""
        )
        if topic in log.topics and len(log.topics[topic]):
            out[name] = log.topics[topic]
    if not out:
        out = {t: a for t, a in sorted(log.topics.items()) if len(a) and not t.endswith(("/quality", "/velocity"))}
        out.pop("/sov/labels", None)
        out.pop("/sim/truth", None)
    return out


def plot_log(path: str | Path, out: str | Path) -> list[Path]:
    """Write the PNGs of one log into ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path, out = Path(path), Path(out)
    log = read_topics(
        path,
        STREAM_TOPICS,
        fields=stream_fields(),
        payload_topics=[t for t in STREAM_TOPICS if not t.startswith("/camera/")],
    )
    if not any(len(a) for a in log.topics.values()):
        raise LogFormatError(f"{path}: none of the plotted topics ({', '.join(STREAM_TOPICS[:5])}) has messages")
    out.mkdir(parents=True, exist_ok=True)
    t0 = _t0(log)
    paths: list[Path] = []
    devices = _devices(log)
    for topic, arr in sorted(log.topics.items()):
        parts = topic.split("/")
        if topic.startswith("/tire/") and topic.endswith("/accel") and len(arr):
            paths += _plot_tactile(plt, parts[2], arr, t0, out)
        elif topic.startswith("/camera/") and topic.endswith("/image/compressed"):
            fps = devices.get(parts[2], {}).get("fps")
            paths += _plot_camera(plt, parts[2], arr, t0, out, fps=float(fps) if fps else None)
    paths += _plot_gnss(plt, log, t0, out)
    paths += _plot_track(plt, log, out)
    paths += _plot_clock(plt, _main_topics(log), t0, out)
    return paths
