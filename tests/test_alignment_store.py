"""The dataset on disk: crash-safe commits (SIGKILL at random points, a failure at every step),
logs identified by content, failing logs reported while the others land."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from sovkit.alignment.dataset import PairedDataset, SplitParams, sha256_file
from sovkit.alignment.pipeline import stage_log
from sovkit.alignment.runner import align_logs
from sovkit.alignment.store import DatasetWriter, image_dir
from sovkit.alignment.windows import WindowParams
from tests.conftest import simulate_text, sov_cmd

SHORT = """
scenario: short-{seed}
seed: {seed}
route:
  - {{road: {road}, length: 500, lighting: day}}
speed:
  - {{phase: accelerate, to: 8.0, accel: 4.0}}
  - {{phase: cruise, distance: 400}}
camera: {{width: 64, height: 36, fps: 30}}
"""


def simulate(tmp: Path, name: str, seed: int, road: str = "asphalt", seconds: float = 16) -> Path:
    return simulate_text(tmp, name, SHORT.format(seed=seed, road=road), seconds)


@pytest.fixture(scope="session")
def short_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three short drives (about 45 pairs each) with different content."""
    tmp = tmp_path_factory.mktemp("short")
    return [simulate(tmp, f"log{i}", seed=40 + i, road=("asphalt", "gravel", "brick")[i]) for i in range(3)]


def snapshot(ds: Path) -> Any:
    """Everything a reader sees (None: no dataset); the top-level files and PairedDataset agree."""
    if not (ds / "manifest.json").exists():
        return None
    paired = PairedDataset(ds)
    table = pq.read_table(ds / "index.parquet").to_pylist()
    tactile = np.load(ds / "tactile.npy")
    assert table == paired.rows and np.array_equal(tactile, paired.tactile)
    images = {r["image"]: hashlib.sha256((ds / r["image"]).read_bytes()).hexdigest() for r in table}
    manifest = json.loads((ds / "manifest.json").read_text())
    return manifest, table, hashlib.sha256(tactile.tobytes()).hexdigest(), images


def test_sigkill_at_random_points_leaves_the_old_or_the_new_dataset(short_logs: list[Path], tmp_path: Path) -> None:
    a, b, _ = short_logs
    base = tmp_path / "base"
    assert subprocess.run(sov_cmd("align", str(a), "--out", str(base), "-q"), timeout=120).returncode == 0
    cases = {  # what the run does: add a log / re-align a log with other parameters
        "add": [str(a), str(b)],
        "replace": [str(a), "--keyframe-every", "3"],
    }
    before, after, took = snapshot(base), {}, {}
    for name, args in cases.items():
        ds = tmp_path / f"after-{name}"
        shutil.copytree(base, ds, symlinks=True)
        t = time.monotonic()
        assert subprocess.run(sov_cmd("align", *args, "--out", str(ds), "-q"), timeout=120).returncode == 0
        took[name], after[name] = time.monotonic() - t, snapshot(ds)
        assert after[name] != before
    rng = np.random.default_rng(16)
    outcomes = []
    for seed in range(6):
        name = ("add", "replace")[seed % 2]
        ds = tmp_path / f"kill-{seed}"
        shutil.copytree(base, ds, symlinks=True)
        proc = subprocess.Popen(sov_cmd("align", *cases[name], "--out", str(ds), "-q"))
        time.sleep(float(rng.uniform(0.3, 1.1)) * took[name])  # from imports to the end of the run
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        state = snapshot(ds)
        assert state in (before, after[name]), f"seed {seed}: a mix of the old and the new dataset"
        outcomes.append("old" if state == before else "new")
        if seed < 2:  # the next run finishes the job (lock released, leftovers removed)
            assert subprocess.run(sov_cmd("align", *cases[name], "--out", str(ds), "-q"), timeout=120).returncode == 0
            assert snapshot(ds) == after[name]
            assert not (ds / ".staging").exists() and len(list((ds / ".gen").iterdir())) == 1
    print("kill outcomes:", outcomes)


def test_a_failure_at_every_step_of_a_commit_leaves_the_old_or_the_new_dataset(
    short_logs: list[Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sovkit.alignment import store

    a, b, _ = short_logs
    params, splits = WindowParams(), SplitParams()
    settings = {**params.__dict__}
    base = tmp_path / "base"
    align_logs([a], base, params, splits)
    before = snapshot(base)

    class Crash(Exception):
        pass

    def run(ds: Path, fail_at: int | None) -> int:
        """Commit log b into ds; the fail_at-th file operation raises (None: never). Returns #ops."""
        calls = [0]
        armed = [False]
        real_replace, real_fsync, real_copy = os.replace, store._fsync, store._copy_range

        def counted(fn: Any) -> Any:
            def wrapper(*args: Any, **kwargs: Any) -> Any:
                if not armed[0]:
                    return fn(*args, **kwargs)
                calls[0] += 1
                if fail_at is not None and calls[0] == fail_at:
                    raise Crash
                return fn(*args, **kwargs)

            return wrapper

        monkeypatch.setattr(store.os, "replace", counted(real_replace))
        monkeypatch.setattr(store, "_fsync", counted(real_fsync))
        monkeypatch.setattr(store, "_copy_range", counted(real_copy))
        try:
            with DatasetWriter(ds, settings, params.length, splits) as w:
                staged = stage_log(b.resolve(), sha256_file(b), ds, params)
                armed[0] = True
                w.commit([staged])
        except Crash:
            pass
        finally:
            monkeypatch.setattr(store.os, "replace", real_replace)
            monkeypatch.setattr(store, "_fsync", real_fsync)
            monkeypatch.setattr(store, "_copy_range", real_copy)
        return calls[0]

    ref = tmp_path / "ref"
    shutil.copytree(base, ref, symlinks=True)
    steps = run(ref, None)
    after = snapshot(ref)
    assert steps >= 8 and after != before
    seen = set()
    for k in range(1, steps + 1):
        ds = tmp_path / f"fail-{k}"
        shutil.copytree(base, ds, symlinks=True)
        run(ds, k)
        state = snapshot(ds)
        assert state in (before, after), f"failure at step {k}: a mix"
        seen.add(state == after)
        with DatasetWriter(ds, settings, params.length, splits):  # reopening cleans up, changes nothing
            pass
        assert snapshot(ds) == state
        referenced = {r["image"] for r in state[1]}
        on_disk = {str(p.relative_to(ds)) for p in (ds / "images").rglob("*.jpg")}
        assert on_disk == referenced, f"failure at step {k}: unreferenced images left after reopening"
    assert seen == {False, True}  # both outcomes happen: the commit point lies inside


def test_same_named_logs_from_two_folders_are_two_sources(short_logs: list[Path], tmp_path: Path) -> None:
    a, b, c = short_logs
    (tmp_path / "mon").mkdir()
    (tmp_path / "tue").mkdir()
    mon, tue = tmp_path / "mon" / "drive.mcap", tmp_path / "tue" / "drive.mcap"
    shutil.copy(a, mon)
    shutil.copy(b, tue)
    ds = tmp_path / "ds"
    summary = align_logs([mon, tue], ds, WindowParams(), SplitParams())
    assert not summary["failed"] and len(summary["aligned"]) == 2
    paired = PairedDataset(ds)
    sources = paired.manifest["sources"]
    assert {s["path"] for s in sources.values()} == {str(mon.resolve()), str(tue.resolve())}
    by_sha = {r["source_sha256"] for r in paired.rows}
    assert by_sha == {sha256_file(mon), sha256_file(tue)}
    assert len({r["image"] for r in paired.rows}) == len(paired.rows)  # no image overwrote another
    assert len(paired) == sum(s["pairs"] for s in sources.values())
    # the Monday file is replaced by other content: its old pairs go, Tuesday's stay
    tue_rows = [r for r in paired.rows if r["source_sha256"] == sha256_file(tue)]
    shutil.copy(c, mon)
    align_logs([mon], ds, WindowParams(), SplitParams())
    again = PairedDataset(ds)
    assert {r["source_sha256"] for r in again.rows} == {sha256_file(c), sha256_file(tue)}
    assert [
        {k: v for k, v in r.items() if k != "id"} for r in again.rows if r["source_sha256"] == sha256_file(tue)
    ] == [{k: v for k, v in r.items() if k != "id"} for r in tue_rows]
    assert not (ds / image_dir(mon.name, sha256_file(a))).exists()  # Monday's old images are removed
    assert (ds / image_dir(tue.name, sha256_file(tue))).is_dir()
    # the same content twice in one run is aligned once
    dup = align_logs([tue, b], tmp_path / "ds2", WindowParams(), SplitParams())  # tue is a copy of b
    assert len(dup["aligned"]) == 1 and dup["skipped"] == [str(b)]


def test_a_failing_log_is_reported_and_the_others_land(short_logs: list[Path], tmp_path: Path) -> None:
    a, b, _ = short_logs
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + os.urandom(4000))
    cut = tmp_path / "empty.mcap"
    cut.write_bytes(b"")
    ds = tmp_path / "ds"
    proc = subprocess.run(
        sov_cmd("align", str(a), str(junk), str(cut), str(b), "--out", str(ds), "--workers", "2"),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 1
    assert "failed:" in proc.stderr and "junk.mcap" in proc.stderr and "empty.mcap" in proc.stderr
    paired = PairedDataset(ds)
    assert {r["source"] for r in paired.rows} == {a.name, b.name}


def test_a_dask_cluster_builds_the_same_dataset_even_when_a_worker_dies(short_logs: list[Path], tmp_path: Path) -> None:
    pytest.importorskip("distributed", reason="the 'cluster' extra")
    psutil = pytest.importorskip("psutil")
    logs = [str(p) for p in short_logs]
    local = tmp_path / "local"
    assert (
        subprocess.run(sov_cmd("align", *logs, "--out", str(local), "--workers", "1", "-q"), timeout=180).returncode
        == 0
    )
    want = snapshot(local)
    dask = tmp_path / "dask"
    proc = subprocess.run(
        sov_cmd("align", *logs, "--out", str(dask), "--scheduler", "local:2", "-q"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert snapshot(dask) == want  # same rows, tactile bytes, image bytes, manifest
    # kill a worker process while the logs are being aligned: its log is redone, the dataset is the same
    killed = tmp_path / "killed"
    run = subprocess.Popen(sov_cmd("align", *logs, "--out", str(killed), "--scheduler", "local:2", "-q"))
    victim = None
    deadline = time.monotonic() + 60
    while victim is None and time.monotonic() < deadline and run.poll() is None:
        staging = killed / ".staging"
        leaves = []
        for c in psutil.Process(run.pid).children(recursive=True):
            with contextlib.suppress(psutil.NoSuchProcess):  # a short-lived child (Dask's spawn helpers) ended
                if not c.children():
                    leaves.append(c)
        if staging.exists() and any(staging.iterdir()) and len(leaves) >= 2:
            victim = leaves[0]
            victim.kill()
        time.sleep(0.05)
    assert run.wait(timeout=300) == 0
    assert victim is not None, "the run ended before a worker could be killed"
    assert snapshot(killed) == want


def test_a_schema_1_dataset_is_converted_and_keeps_its_pairs(short_logs: list[Path], tmp_path: Path) -> None:
    """A dataset of the earlier layout (real files, sources keyed by file name) gains a log."""
    import pyarrow as pa
    import pyarrow.parquet as pq_

    a, b, _ = short_logs
    new = tmp_path / "new"
    align_logs([a], new, WindowParams(), SplitParams())
    paired = PairedDataset(new)
    old = tmp_path / "old"  # rebuild it the way the schema-1 writer left it
    (old / "images" / a.stem).mkdir(parents=True)
    table = pq_.read_table(new / "index.parquet").drop_columns(["source_sha256", "odometry"])
    images = [f"images/{a.stem}/{Path(i).name}" for i in table.column("image").to_pylist()]
    for src, dst in zip(table.column("image").to_pylist(), images, strict=True):
        shutil.copy(new / src, old / dst)
    table = table.set_column(table.column_names.index("image"), "image", pa.array(images))
    pq_.write_table(table, old / "index.parquet")
    np.save(old / "tactile.npy", np.asarray(paired.tactile))
    manifest = dict(paired.manifest)
    src = next(iter(manifest["sources"].values()))
    keep = ("sha256", "params_hash", "pairs", "keyframes", "rejected", "odometry")
    manifest["sources"] = {a.name: {k: src[k] for k in keep}}
    manifest["schema_version"] = 1
    (old / "manifest.json").write_text(json.dumps(manifest))
    before = PairedDataset(old)
    rows_before = [{k: v for k, v in r.items() if k not in ("id", "split")} for r in before.rows]
    tactile_before = np.asarray(before.tactile).copy()
    summary = align_logs([a, b], old, WindowParams(), SplitParams())
    assert summary["skipped"] == [str(a)]  # recognised by content: not aligned again
    after = PairedDataset(old)
    assert (old / "current").is_symlink() and (old / "tactile.npy").is_symlink()
    kept = [i for i, r in enumerate(after.rows) if r["source"] == a.name]
    new_cols = ("id", "split", "source_sha256", "odometry")
    got = [{k: v for k, v in after.rows[i].items() if k not in new_cols} for i in kept]
    assert got == rows_before and np.array_equal(np.asarray(after.tactile)[kept], tactile_before)
    assert all((old / after.rows[i]["image"]).read_bytes()[:2] == b"\xff\xd8" for i in kept)
    assert {r["source"] for r in after.rows} == {a.name, b.name}


def test_a_dataset_without_speed_t0_says_to_align_again(short_logs: list[Path], tmp_path: Path) -> None:
    """Issue 29 item 3: rows of a schema-2 dataset have no ``speed_t0_mps`` (the model's speed condition):
    asking for it says to re-run `sov align`, and extending the dataset never mixes such rows with new ones."""
    from sovkit.alignment.dataset import DatasetError, condition_speed

    a, b, _ = short_logs
    ds = tmp_path / "ds"
    align_logs([a], ds, WindowParams(), SplitParams())
    gen = ds / os.readlink(ds / "current")  # make it what a schema-2 `sov align` left
    pq.write_table(pq.read_table(gen / "index.parquet").drop_columns(["speed_t0_mps"]), gen / "index.parquet")
    manifest = json.loads((gen / "manifest.json").read_text())
    (gen / "manifest.json").write_text(json.dumps({**manifest, "schema_version": 2}))
    old = PairedDataset(ds)
    assert len(old) > 10 and "speed_t0_mps" not in old[0]
    with pytest.raises(DatasetError, match=r"'speed_t0_mps'.*re-run `sov align`"):
        condition_speed(old[0])
    before = snapshot(ds)
    with pytest.raises(DatasetError, match=rf"no speed_t0_mps.*re-run `sov align` with all its logs.*{a.name}"):
        align_logs([b], ds, WindowParams(), SplitParams())
    assert snapshot(ds) == before  # nothing aligned into it, nothing mixed
    summary = align_logs([a, b], ds, WindowParams(), SplitParams())
    assert summary["skipped"] == [] and sorted(summary["aligned"]) == sorted(str(p.resolve()) for p in (a, b))
    new = PairedDataset(ds)
    assert new.manifest["schema_version"] == 3 and {r["source"] for r in new.rows} == {a.name, b.name}
    speeds = [condition_speed(r) for r in new.rows]
    assert all(np.isfinite(speeds)) and min(speeds) >= WindowParams().min_speed
    assert align_logs([a, b], ds, WindowParams(), SplitParams())["skipped"] == [str(a), str(b)]


def test_a_local_cluster_starts_once_per_process_and_its_workers_keep_malloc_dynamic() -> None:
    """A second call finds the `local:N` cluster running (no start-up), and its workers run without
    Dask's MALLOC_TRIM_THRESHOLD_ (which fixes glibc's mmap threshold: 1.6x the CPU per log) but
    with Dask's other settings (one BLAS thread)."""
    pytest.importorskip("distributed", reason="the 'cluster' extra")
    from sovkit.alignment import runner

    try:
        client, owned = runner._client("local:1")
        again, _ = runner._client("local:1")
        assert again is client and not owned
        env = client.run(lambda: (os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.environ.get("OMP_NUM_THREADS")))
        assert list(env.values()) == [(None, "1")]
    finally:
        runner._close_clusters()


def test_split_column_hashes_once_a_log_or_segment_and_equals_the_row_by_row_rule() -> None:
    import hashlib

    from sovkit.alignment.dataset import SplitParams, _bucket, split_column

    rng = np.random.default_rng(0)
    shas = np.array([hashlib.sha256(bytes([int(i)])).hexdigest() for i in rng.integers(0, 20, 3000)], dtype=object)
    s0 = rng.uniform(0, 5000, 3000)
    for by in ("drive", "segment"):
        sp = SplitParams(by=by, val=0.2, test=0.2)
        got, segment = split_column(shas, s0, sp, 19.4)
        first = np.floor_divide(s0, sp.segment_m).astype(np.int64)
        last = np.floor_divide(s0 + 19.4, sp.segment_m).astype(np.int64)
        if by == "drive":
            ref = [_bucket(h, sp) for h in shas]
        else:
            ref = []
            for h, a, b in zip(shas, first, last, strict=True):
                names = {_bucket(f"{h}:{g}", sp) for g in range(a, b + 1)}
                ref.append(names.pop() if len(names) == 1 else "excluded")
            assert segment.tolist() == first.tolist()
        assert got == ref
        assert {"train", "val", "test"} <= set(got)
