"""``align_logs``: one task per log (in-process, a process pool, or a Dask cluster), committed as they finish.

Each task (:func:`sovkit.alignment.pipeline.stage_log`) writes its log's result to the
dataset's staging area and returns a small summary; the parent commits it as soon as it
arrives (:class:`sovkit.alignment.store.DatasetWriter`), so memory does not grow with the
number of logs, a failing log is reported while the others land, and the dataset on disk is
always a complete generation, and the dataset card (``README.md``, :mod:`.card`) is
rewritten after every commit. Logs that finish while a commit runs are committed together in
the next one, so commits (each writes a whole generation) never hold back the workers and
their number stays below the number of logs. With Dask (``scheduler="tcp://host:8786"`` or
``"local:N"``) the tasks carry the logs' paths, never their bytes: the logs and the dataset
must be on storage every worker sees at the same path; a worker that dies mid-log has its
task rerun by the scheduler, and what the dead one wrote is never referenced. A ``local:N``
cluster is started once per process and kept for later calls; a running cluster
(``tcp://``) is only connected to, and each worker imports the alignment code once, at its
first task.
"""

from __future__ import annotations

import atexit
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sovkit.alignment.card import write_card
from sovkit.alignment.dataset import CONDITION_SPEED, SCHEMA_VERSION, DatasetError, SplitParams, sha256_file
from sovkit.alignment.labels import LabelRow
from sovkit.alignment.pipeline import stage_log
from sovkit.alignment.store import DatasetWriter, Staged, image_dir
from sovkit.alignment.windows import WindowParams
from sovkit.errors import ConfigError, LogFormatError

Task = tuple[Path, str]  # log path, sha256


def _safe_stage(path: Path, sha: str, out: str, params: WindowParams, labels: list[LabelRow] | None) -> Staged:
    """stage_log, with an unexpected error turned into a failed result (this log only)."""
    try:
        return stage_log(path, sha, out, params, labels)
    except Exception as exc:  # one log's bug must not stop the others
        return _failed((path, sha), f"{type(exc).__name__}: {exc}")


def _failed(task: Task, why: str) -> Staged:
    path, sha = task
    return Staged(path.name, str(path.resolve()), sha, image_dir(path.name, sha), error=why)


def _results(done: Iterable[Any], futures: Mapping[Any, Task]) -> list[Staged]:
    """Finished futures (of a process pool or a Dask cluster) in task order; one that raised is a failed log."""
    batch = []
    for fut in sorted(done, key=lambda f: futures[f]):
        try:
            batch.append(fut.result())
        except BrokenProcessPool:
            batch.append(_failed(futures[fut], "a worker process died while aligning it"))
        except Exception as exc:  # e.g. Dask's KilledWorker after repeated deaths
            batch.append(_failed(futures[fut], f"{type(exc).__name__}: {exc}"))
    return batch


def _local(
    tasks: Sequence[Task], out: str, params: WindowParams, labels: list[LabelRow] | None, workers: int
) -> Iterator[list[Staged]]:
    """Batches of results: every log that finished while the previous batch was being committed."""
    if workers <= 1 or len(tasks) <= 1:
        for path, sha in tasks:
            yield [_safe_stage(path, sha, out, params, labels)]
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks), os.cpu_count() or 1)) as pool:
        futures: dict[Future[Staged], Task] = {
            pool.submit(_safe_stage, p, sha, out, params, labels): (p, sha) for p, sha in tasks
        }
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            yield _results(done, futures)


_CLUSTERS: dict[str, Any] = {}  # local:N -> (LocalCluster, Client), kept for later calls of this process


def _close_clusters() -> None:
    for cluster, client in _CLUSTERS.values():
        client.close()
        cluster.close()
    _CLUSTERS.clear()


def worker_environ() -> dict[str, Any]:
    """Dask's environment for the worker processes its nannies spawn, without MALLOC_TRIM_THRESHOLD_.

    Dask sets MALLOC_TRIM_THRESHOLD_=65536 there; any such setting fixes glibc's mmap threshold
    at 128 KiB, so every large numpy temporary is mapped and faulted in anew: one log aligned in
    3.3 s of CPU instead of 2.0 s, with 15x the page faults (this machine, 2026-12-22).
    """
    import dask

    environ = dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {}
    return {k: v for k, v in dict(environ).items() if k != "MALLOC_TRIM_THRESHOLD_"}


def _client(scheduler: str) -> tuple[Any, bool]:
    """A Dask client for ``scheduler`` and whether the caller closes it (local clusters are kept)."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise ConfigError("--scheduler needs dask.distributed: pip install 'sovkit[cluster]'") from exc
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
        except ValueError as exc:
            raise ConfigError(f"--scheduler {scheduler!r}: expected local:N (N workers) or tcp://HOST:PORT") from exc
        kept = _CLUSTERS.get(scheduler)
        if kept is not None and kept[1].status == "running":
            return kept[1], False
        # started once per process: a later align_logs call of this process pays no start-up
        with dask.config.set({"distributed.nanny.pre-spawn-environ": worker_environ()}):
            cluster = LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
            )
        client = Client(cluster, timeout="30s")  # type: ignore[no-untyped-call]
        if not _CLUSTERS:
            atexit.register(_close_clusters)
        _CLUSTERS[scheduler] = (cluster, client)
        return client, False
    if "://" not in scheduler:
        raise ConfigError(f"--scheduler {scheduler!r}: expected local:N (N workers) or tcp://HOST:PORT")
    try:
        return Client(scheduler, timeout="30s"), True  # type: ignore[no-untyped-call]
    except OSError as exc:
        raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from exc


def _dask(
    tasks: Sequence[Task], out: str, params: WindowParams, labels: list[LabelRow] | None, scheduler: str
) -> Iterator[list[Staged]]:
    """Batches of results from a Dask cluster; logs go to the workers by path (shared storage)."""
    from distributed import as_completed as dask_completed

    client, owned = _client(scheduler)
    try:
        futures = {
            client.submit(_safe_stage, p, sha, out, params, labels, pure=False, key=f"align-{sha[:16]}"): (p, sha)
            for p, sha in tasks
        }
        for done in dask_completed(futures).batches():  # type: ignore[no-untyped-call]
            yield _results(done, futures)
    finally:
        if owned:
            client.close()  # type: ignore[no-untyped-call]


def _check_stale(writer: DatasetWriter, tasks: Sequence[Task]) -> None:
    """A dataset aligned before this schema is extended only when all its logs are aligned again."""
    if not writer.stale:
        return
    given = {sha for _, sha in tasks} | {str(p) for p, _ in tasks}
    src = writer.manifest["sources"]
    missing = {k for k in writer.stale if k not in given and src[k].get("path", "") not in given}
    if missing:
        names = ", ".join(writer.stale_names(missing))
        raise DatasetError(
            f"{writer.root}: aligned by an older sovkit (its rows have no {CONDITION_SPEED}, schema < "
            f"{SCHEMA_VERSION}); re-run `sov align` with all its logs, including {names}, or into a new dataset"
        )


def align_logs(
    logs: Sequence[str | Path],
    out: str | Path,
    params: WindowParams,
    splits: SplitParams,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = None,
    labels: list[LabelRow] | None = None,
) -> dict[str, Any]:
    """Align ``logs`` into the dataset ``out`` (incremental: unchanged logs are skipped)."""
    settings = asdict(params)
    if labels is not None:  # a labels file changes the pairs: it is part of the parameters
        settings["labels"] = [asdict(r) for r in labels]
    root = Path(out).resolve()
    failed: dict[str, str] = {}
    aligned: list[str] = []
    skipped: list[str] = []
    added = 0
    with DatasetWriter(root, settings, params.length, splits) as writer:
        tasks: list[Task] = []
        seen: set[str] = set()
        paths = [Path(log) for log in logs]
        for p in paths:
            if not p.is_file():
                raise LogFormatError(f"{p}: no such log")
        # hashlib and file reads release the GIL: threads hash several logs at once
        threads = min(len(paths), max(workers, (os.cpu_count() or 1) if scheduler else 1))
        with ThreadPoolExecutor(max_workers=max(threads, 1)) as hashing:
            shas = list(hashing.map(sha256_file, paths))
        for p, sha in zip(paths, shas, strict=True):
            if sha in seen or writer.up_to_date(sha):
                skipped.append(str(p))
            else:
                tasks.append((p.resolve(), sha))
            seen.add(sha)
        _check_stale(writer, tasks)
        results = (
            _dask(tasks, str(root), params, labels, scheduler)
            if scheduler
            else _local(tasks, str(root), params, labels, workers)
        )
        held: list[Staged] = []  # re-aligning an older schema: one commit, so old and new rows never mix
        for batch in results:  # what finished during the last commit is committed together
            good = [s for s in batch if not s.error]
            failed.update({s.path: s.error for s in batch if s.error})
            if writer.stale:
                held += good
            elif good:
                added += writer.commit(good)
                write_card(root)  # the card's text follows every commit (its figures: `sov dataset card`)
                aligned += [s.path for s in good]
            if progress:
                for staged in batch:
                    progress(staged.name)
        if held:
            added += writer.commit(held)
            write_card(root)
            aligned += [s.path for s in held]
        pairs = int(writer.manifest["pairs"])
    return {"added_pairs": added, "aligned": aligned, "skipped": skipped, "failed": failed, "pairs": pairs}
