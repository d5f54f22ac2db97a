"""``align_logs``: one task per log (in-process, a process pool, or a Dask cluster), one commit per log.

Each task (:func:`sovkit.alignment.pipeline.stage_log`) writes its log's result to the
dataset's staging area and returns a small summary; the parent commits it as soon as it
arrives (:class:`sovkit.alignment.store.DatasetWriter`), so memory does not grow with the
number of logs, a failing log is reported while the others land, and the dataset on disk is
always a complete generation. With Dask (``scheduler="tcp://host:8786"`` or ``"local:N"``)
the logs and the dataset must be on storage every worker sees at the same path; a worker
that dies mid-log has its task rerun by the scheduler, and what the dead one wrote is never
referenced.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict
from pathlib import Path
from typing import Any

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


def _local(
    tasks: Sequence[Task], out: str, params: WindowParams, labels: list[LabelRow] | None, workers: int
) -> Iterator[Staged]:
    if workers <= 1 or len(tasks) <= 1:
        for path, sha in tasks:
            yield _safe_stage(path, sha, out, params, labels)
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks), os.cpu_count() or 1)) as pool:
        futures: dict[Future[Staged], Task] = {
            pool.submit(_safe_stage, p, sha, out, params, labels): (p, sha) for p, sha in tasks
        }
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except BrokenProcessPool:
                yield _failed(futures[fut], "a worker process died while aligning it")
            except Exception as exc:
                yield _failed(futures[fut], f"{type(exc).__name__}: {exc}")


def _dask(
    tasks: Sequence[Task], out: str, params: WindowParams, labels: list[LabelRow] | None, scheduler: str
) -> Iterator[Staged]:
    try:
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_completed
    except ImportError as exc:
        raise ConfigError("--scheduler needs dask.distributed: pip install 'sovkit[cluster]'") from exc
    cluster = None
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
        except ValueError as exc:
            raise ConfigError(f"--scheduler {scheduler!r}: expected local:N (N workers) or tcp://HOST:PORT") from exc
        cluster = LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
        )
        address: Any = cluster
    elif "://" in scheduler:
        address = scheduler
    else:
        raise ConfigError(f"--scheduler {scheduler!r}: expected local:N (N workers) or tcp://HOST:PORT")
    try:
        client = Client(address, timeout="30s")  # type: ignore[no-untyped-call]
    except OSError as exc:
        if cluster is not None:
            cluster.close()
        raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from exc
    try:
        futures = {
            client.submit(_safe_stage, p, sha, out, params, labels, pure=False, key=f"align-{sha[:16]}"): (p, sha)
            for p, sha in tasks
        }
        for fut in dask_completed(futures):  # type: ignore[no-untyped-call]
            try:
                yield fut.result()
            except Exception as exc:  # e.g. KilledWorker after repeated deaths
                yield _failed(futures[fut], f"{type(exc).__name__}: {exc}")
    finally:
        client.close()  # type: ignore[no-untyped-call]
        if cluster is not None:
            cluster.close()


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
        for log in logs:
            p = Path(log)
            if not p.is_file():
                raise LogFormatError(f"{p}: no such log")
            sha = sha256_file(p)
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
        for staged in results:
            if staged.error:
                failed[staged.path] = staged.error
            elif writer.stale:
                held.append(staged)
            else:
                added += writer.commit([staged])
                aligned.append(staged.path)
            if progress:
                progress(staged.name)
        if held:
            added += writer.commit(held)
            aligned += [s.path for s in held]
        pairs = int(writer.manifest["pairs"])
    return {"added_pairs": added, "aligned": aligned, "skipped": skipped, "failed": failed, "pairs": pairs}
