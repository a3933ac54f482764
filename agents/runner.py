"""Run independent experiment tasks on a local process pool or a Ray cluster, appending results
as they arrive.

A task is ``(key, function, kwargs)``: ``function(**kwargs)`` returns a list of row dicts, each
stamped with the task's ``key`` fields. Rows go to a JSON-lines stream one whole line at a time
(``agents.results_io.append_jsonl``), so an interrupted run loses nothing finished, and a rerun
skips the tasks whose key is already there: it resumes instead of repeating.

One row set per task key, always: repeated tasks are run once, a lock file beside the stream
(``STREAM.lock``) stops a second run on the same stream at once, and the stream's directory is
checked for writing before any work starts. Local workers are capped at the number of tasks and
of CPUs, and die with the process that started them (Linux: ``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import shutil
import signal
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed

from agents.results_io import Progress, ResultsError, append_jsonl, read_jsonl

MIN_FREE_BYTES = 1 << 20  # refuse to start on a disk with less than this free


class TasksFailed(RuntimeError):
    """Some tasks of a run raised; the message counts them and quotes the first (the others'
    results are saved)."""


def task_key(row: dict, fields: tuple[str, ...]) -> tuple:
    return tuple(_hashable(row.get(f)) for f in fields)


def _hashable(value):
    if isinstance(value, dict):
        return tuple(sorted((k, _hashable(v)) for k, v in value.items()))
    return tuple(_hashable(v) for v in value) if isinstance(value, (list, tuple)) else value


def run_tasks(
    tasks,
    stream: str,
    key_fields: tuple[str, ...],
    workers: int = 1,
    label: str = "tasks",
    backend: str = "local",
    address: str | None = None,
    required: tuple[str, ...] = (),
    rows_per_task: int | None = None,
) -> list[dict]:
    """Run the tasks not yet in ``stream``; return every row (old and new) of the given tasks.

    ``backend="local"``: ``workers`` processes (1: in this process). ``backend="ray"``: Ray tasks
    on the cluster at ``address`` (None starts a local Ray instance); the same seeds give the same
    rows, since every task seeds itself from its arguments. ``required``: fields every stored row
    must have (else ``ResultsError`` naming file and line); ``rows_per_task``: keep at most that
    many rows per key (the first), for streams another program may have appended to twice.
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"backend={backend!r}; choose 'local' or 'ray'")
    with _exclusive(stream):
        unique = _first_per_key(tasks, lambda task: task_key(task[0], key_fields), 1)
        return _run_locked(unique, stream, key_fields, workers, label, backend, address, required, rows_per_task)


def _first_per_key(items, key, limit: int) -> list:
    """``items`` in order, keeping at most the first ``limit`` of each ``key(item)``."""
    counts: dict = {}
    kept = []
    for item in items:
        k = key(item)
        counts[k] = counts.get(k, 0) + 1
        if counts[k] <= limit:
            kept.append(item)
    return kept


@contextlib.contextmanager
def _exclusive(stream: str):
    """Hold ``stream.lock`` for the run; fail at once, with one line, if another run holds it or
    the directory cannot take results."""
    import fcntl

    directory = os.path.dirname(os.path.abspath(stream))
    try:
        os.makedirs(directory, exist_ok=True)
        fh = open(stream + ".lock", "a")
    except OSError as exc:
        raise ResultsError(f"{directory}: cannot write results there ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ResultsError(f"{stream} is being written by another run (it holds {stream}.lock); "
                               "wait for it or choose another --out") from None
        if not os.access(directory, os.W_OK) or (os.path.exists(stream) and not os.access(stream, os.W_OK)):
            raise ResultsError(f"{stream}: not writable")
        if shutil.disk_usage(directory).free < MIN_FREE_BYTES:
            raise ResultsError(f"{directory}: the disk is full (less than {MIN_FREE_BYTES >> 20} MiB free)")
        yield
    finally:
        fh.close()  # releases the lock


def _run_locked(tasks, stream, key_fields, workers, label, backend, address, required, rows_per_task):
    rows = read_jsonl(stream, required)
    if rows_per_task is not None:
        rows = _first_per_key(rows, lambda row: task_key(row, key_fields), rows_per_task)
    done = {task_key(r, key_fields) for r in rows}
    wanted = {task_key(key, key_fields) for key, _, _ in tasks}
    todo = [(key, fn, kw) for key, fn, kw in tasks if task_key(key, key_fields) not in done]
    if len(todo) < len(tasks):
        print(f"resuming: {len(tasks) - len(todo)} of {len(tasks)} {label} already in {stream}")
    progress = Progress(len(todo), label)

    def record(key: dict, result: list[dict]) -> None:
        for row in result:
            row = {**row, **key}
            append_jsonl(stream, row)
            rows.append(row)
        progress.update()

    errors: list[tuple[dict, BaseException]] = []
    if backend == "local":
        cpus = os.cpu_count() or 1
        if workers > cpus:
            print(f"{label}: {workers} workers asked, {cpus} CPUs: running {cpus}", file=sys.stderr)
        workers = min(workers, cpus, max(len(todo), 1))
    if backend == "ray" and todo:
        _run_on_ray(todo, record, address, workers, errors)
    elif workers <= 1:
        for key, fn, kw in todo:
            try:
                result = fn(**kw)
            except Exception as exc:  # keep going: finished tasks must not be lost
                errors.append((key, exc))
                continue
            record(key, result)
    elif todo:
        # Spawned, not forked: a parent that has loaded torch (a PPO policy) or OpenCV threads
        # deadlocks forked workers.
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_die_with_parent)
        try:
            futures = {pool.submit(fn, **kw): key for key, fn, kw in todo}
            for future in as_completed(futures):
                try:
                    result = future.result()
                except Exception as exc:
                    errors.append((futures[future], exc))
                    continue
                record(futures[future], result)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)  # on a failed write, nothing more starts
    if errors:
        key, exc = errors[0]
        raise TasksFailed(
            f"{len(errors)} of {len(todo)} {label} failed (results of the others are saved in {stream}); "
            f"first: {key}: {exc!r}"
        ) from exc
    return [r for r in rows if task_key(r, key_fields) in wanted]


def _die_with_parent() -> None:
    """In a pool worker: get SIGTERM when the parent dies (Linux), rather than living on blocked
    on the task queue."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before the call
        os._exit(1)


def _run_on_ray(todo, record, address: str | None, workers: int, errors: list) -> None:
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError('--backend ray needs Ray: pip install "slam_gym[ray]"') from exc
    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
        ray.init(ignore_reinit_error=True, log_to_driver=False, **kwargs)
    try:
        remote = ray.remote(_call)
        pending = {remote.remote(fn, kw): key for key, fn, kw in todo}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                key = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:
                    errors.append((key, exc))
                    continue
                record(key, result)
    finally:
        if started_here:
            ray.shutdown()


def _call(fn, kwargs):
    return fn(**kwargs)
