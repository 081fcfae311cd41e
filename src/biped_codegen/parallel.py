"""The one parallel runner of the project, on dask.distributed (push-sweep, family, montecarlo).

Local by default: a :class:`distributed.LocalCluster` of worker processes (spawned, not forked),
one per core (or ``workers``), each single-threaded with one BLAS thread. Or an existing cluster
by address: ``scheduler="tcp://HOST:PORT"`` (or the environment variable ``BIPED_SCHEDULER``).

Before any run a pre-flight check on every worker (:func:`worker_check`) compares its compiled
library's manifest with the client's, loads the library, and checks that it can use the NMPC's
C cache (``generated/nlp/`` writable, a C compiler on PATH). A worker that fails stops
everything with a :class:`ClusterError` naming it and what to run. An unreachable scheduler
fails after :data:`CONNECT_TIMEOUT_S`, naming the address.

A run that raises on a worker becomes a failed :class:`Outcome` with its message and the
worker's address; the others go on. With a ``journal`` (a JSON-lines file) every outcome is
appended to it as it arrives, and a later call with the same jobs reuses the successful ones
instead of running them again (:func:`run_jobs`), so an interrupted report resumes.

A worker needs: this package installed, ``make codegen`` done in the checkout it imports, a C
compiler, and a writable ``generated/``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from biped_codegen.progress import bar

#: Environment variable naming a scheduler address (``tcp://HOST:PORT``).
SCHEDULER_ENV = "BIPED_SCHEDULER"
#: Seconds to connect to a scheduler, and then for its first worker to be there.
CONNECT_TIMEOUT_S = 5.0
#: One BLAS/OpenMP thread per worker process (set before a worker process starts).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Dask's worker environment entries the local cluster leaves out: MALLOC_TRIM_THRESHOLD_
#: (64 KiB) makes glibc return freed memory to the system eagerly, which short simulations
#: with many small arrays do not need (glibc's default applies instead).
WORKER_ENV_DROP = ("MALLOC_TRIM_THRESHOLD_",)
#: Dask settings of the local cluster's workers: no statistical profiler (it samples the
#: running simulation's stack every 10 ms, about 10 % of its time), a slower event-loop tick,
#: no GIL monitor, the system and memory monitors every 2 s instead of 0.1-0.5 s.
WORKER_CONFIG = {"distributed.worker.profile.enabled": False,
                 "distributed.admin.tick.interval": "500ms",
                 "distributed.admin.system-monitor.gil.enabled": False,
                 "distributed.admin.system-monitor.interval": "2s",
                 "distributed.worker.memory.monitor-interval": "2s"}
#: Manifest entries that must be the same on every worker as on the client.
MANIFEST_KEYS = ("source_hash", "library_sha256", "param_layout")


class ClusterError(RuntimeError):
    """The cluster cannot run the simulations: the scheduler is unreachable or has no worker,
    or a worker failed the pre-flight check. The message names the address and what to do."""


@dataclass(frozen=True)
class Outcome:
    """One job's result: ``value`` (what the function returned) or ``error`` (its message),
    and ``worker``, the address of the worker that ran it (None if unknown)."""

    value: Any
    error: str | None
    worker: str | None

    @property
    def ok(self) -> bool:
        """True when the job returned."""
        return self.error is None


@dataclass(frozen=True)
class Batch:
    """The outcomes of :func:`run_jobs`, in the order of the jobs, with where they ran."""

    outcomes: list[Outcome]
    workers: int  # workers of the cluster
    scheduler: str | None  # the address, or None for the local cluster
    wall_s: float  # cluster start to last result, s

    @property
    def failed(self) -> int:
        """Number of jobs that raised."""
        return sum(not o.ok for o in self.outcomes)


def scheduler_address(scheduler: str | None = None) -> str | None:
    """The scheduler to use: ``scheduler``, else ``$BIPED_SCHEDULER``, else None (local)."""
    addr = scheduler if scheduler else os.environ.get(SCHEDULER_ENV, "").strip()
    return addr or None


def _positive_workers(workers: int | None) -> int:
    n = workers if workers is not None else (os.cpu_count() or 1)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"workers: must be an integer >= 1, got {workers!r}")
    return n


# -- the pre-flight check ----------------------------------------------------------------------


def worker_check() -> dict[str, Any]:
    """Run on a worker: its manifest entries, and the problems that stop it from running."""
    from biped_codegen.compiled import LibraryError, load_model
    from biped_codegen.manifest import generated_dir, read_manifest

    folder = generated_dir()
    problems: list[str] = []
    actions: list[str] = []
    manifest = read_manifest(folder)
    if manifest is None:
        problems.append(f"no compiled library in {folder} (manifest.json missing)")
        actions.append("`make codegen`")
    else:
        try:
            load_model(folder)
        except LibraryError as exc:
            problems.append(str(exc))
            actions.append("`make codegen`")
    nlp = folder / "nlp"
    probe = nlp if nlp.exists() else folder
    if not (probe.is_dir() and os.access(probe, os.W_OK | os.X_OK)):
        problems.append(f"the NMPC cache {nlp} is not writable")
        actions.append(f"make {probe} writable")
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc.split()[0] if cc.split() else "cc") is None:
        problems.append(f"no C compiler ({cc!r} not on PATH)")
        actions.append("install a C compiler (e.g. gcc) or set CC")
    return {"generated": str(folder), "problems": problems, "actions": actions,
            "manifest": {k: (manifest or {}).get(k) for k in MANIFEST_KEYS}}


def _client_manifest() -> dict[str, Any]:
    from biped_codegen.manifest import read_manifest

    m = read_manifest() or {}
    return {k: m.get(k) for k in MANIFEST_KEYS}


def preflight(client: Any) -> int:
    """Check every worker of ``client`` (:func:`worker_check`); returns their number.

    Raises :class:`ClusterError` naming each failing worker and what to run there."""
    try:
        reports = client.run(worker_check, on_error="return")
    except Exception as exc:  # the check could not even be sent
        raise ClusterError(f"pre-flight check failed: {type(exc).__name__}: {exc}") from None
    if not reports:
        raise ClusterError("the cluster has no worker")
    mine = _client_manifest()
    bad = []
    for addr, rep in sorted(reports.items()):
        if isinstance(rep, BaseException):
            bad.append(f"worker {addr}: the check raised {type(rep).__name__}: {rep} (is "
                       f"biped_codegen installed there?); install the package on that worker")
            continue
        problems, actions = list(rep["problems"]), list(rep["actions"])
        if not problems and rep["manifest"] != mine:
            problems.append(f"its compiled library ({rep['generated']}, source hash "
                            f"{str(rep['manifest'].get('source_hash'))[:12]}) differs from "
                            f"the client's (source hash {str(mine.get('source_hash'))[:12]})")
            actions.append("`make codegen` from the same sources as the client")
        if problems:
            todo = "; ".join(dict.fromkeys(actions))
            bad.append(f"worker {addr}: {'; '.join(problems)}. On that worker's machine: {todo}")
    if bad:
        raise ClusterError("pre-flight check failed, nothing was run:\n  " + "\n  ".join(bad))
    return len(reports)


# -- the cluster -------------------------------------------------------------------------------


@contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None,
                connect_timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Any]:
    """A checked ``distributed.Client``: to ``scheduler`` (see :func:`scheduler_address`), or
    to a new local cluster of ``workers`` processes (default: one per core). Runs
    :func:`preflight`; raises :class:`ClusterError` on an unreachable scheduler or a bad
    worker, ValueError on a bad ``workers``."""
    import dask
    from distributed import Client, LocalCluster

    addr = scheduler_address(scheduler)
    if addr is None:
        n = _positive_workers(workers)
        env = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ",
                                                 {}).items() if k not in WORKER_ENV_DROP}
        env.update(WORKER_ENV)
        with dask.config.set({"distributed.nanny.pre-spawn-environ": env, **WORKER_CONFIG}):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                   silence_logs=logging.ERROR)  # (":0": no clash on 8787)
        try:
            with Client(cluster) as client:
                client.wait_for_workers(n, timeout=60)
                preflight(client)
                yield client
        finally:
            cluster.close()
        return
    try:
        client = Client(addr, timeout=connect_timeout_s)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"--scheduler {addr}: cannot connect within {connect_timeout_s:g} s "
                           f"({type(exc).__name__}: {exc}); is a `dask scheduler` running "
                           f"there?") from None
    try:
        try:
            client.wait_for_workers(1, timeout=connect_timeout_s)
        except (TimeoutError, OSError):
            raise ClusterError(f"--scheduler {addr}: no worker joined within "
                               f"{connect_timeout_s:g} s; start `dask worker {addr}`") from None
        preflight(client)
        yield client
    finally:
        client.close()


_FROZEN = False


def _call(fn: Callable[[Any], Any], job: Any) -> tuple[Any, str | None, str | None]:
    """On a worker: (fn(job), None, address), or (None, "Type: message", address).

    Before the worker's first job, its own long-lived objects (Dask's state, the imports) are
    moved out of the garbage collector's view (``gc.freeze``), so that the collections the
    simulation triggers do not walk them."""
    global _FROZEN
    if not _FROZEN:
        import gc

        gc.collect()
        gc.freeze()
        _FROZEN = True
    try:
        from distributed import get_worker

        addr: str | None = get_worker().address
    except (ImportError, ValueError):
        addr = None
    try:
        return fn(job), None, addr
    except Exception as exc:
        return None, f"{type(exc).__name__}: {exc}", addr


class BackgroundClient:
    """:func:`open_client` started in a thread, so that a local cluster starts (its worker
    processes spawn and import) while this process does other work, e.g. a reference run.
    :meth:`client` waits for it (raising what ``open_client`` raised); :meth:`close` shuts it
    down. Use as a context manager."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._cm = open_client(scheduler, workers)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="biped-cluster")
        self._started = self._pool.submit(self._cm.__enter__)

    def client(self) -> Any:
        """The checked client, once the cluster is up."""
        return self._started.result()

    def close(self) -> None:
        """Shut the cluster down (after it finished starting, if it was still starting)."""
        try:
            if self._started.exception() is None:  # waits for the start
                # in the thread that entered it (the client's context variables live there)
                self._pool.submit(self._cm.__exit__, None, None, None).result()
        finally:
            self._pool.shutdown(wait=True)

    def __enter__(self) -> BackgroundClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], scheduler: str | None = None,
             workers: int | None = None, progress: Callable[[str], None] | None = None,
             label: str = "runs", client: Any = None, journal: Path | None = None) -> Batch:
    """Run ``fn(job)`` for every job on the cluster (:func:`open_client`, or ``client``, a
    client already open, e.g. :meth:`BackgroundClient.client`); ``fn`` must be a
    module-level function (sent by reference). ``progress`` gets bar lines: runs done/total,
    failures, time left. Local clusters get ``min(workers, jobs to run)`` processes.

    ``journal``: a JSON-lines file (see :class:`Journal`). Each outcome is appended to it as
    it arrives (flushed and fsynced); the jobs whose :func:`job_key` has a successful outcome
    there already are not run again, their outcomes are the journal's (failed ones are run
    again). With a journal every value is its JSON round trip, fresh or resumed alike."""
    from contextlib import nullcontext

    from distributed import as_completed

    say = progress or (lambda _line: None)
    t0 = time.perf_counter()
    outcomes: list[Outcome | None] = [None] * len(jobs)
    book = Journal(journal, fn) if journal is not None else None
    try:
        keys = [book.key(job) for job in jobs] if book is not None else []
        if book is not None:
            outcomes = [book.done.get(key) for key in keys]
        todo = [i for i, o in enumerate(outcomes) if o is None]
        if book is not None and len(todo) < len(jobs):
            say(f"resuming {len(jobs) - len(todo)} of {len(jobs)} {label} from {book.path}"
                + (f" ({book.unreadable} unreadable lines ignored)" if book.unreadable else ""))
        n_local = min(_positive_workers(workers), max(len(todo), 1))
        opened = nullcontext(client) if client is not None else open_client(scheduler, n_local)
        with opened as client:
            n_workers = len(client.scheduler_info(n_workers=-1)["workers"]) \
                if _has_n_workers_arg(client) else len(client.scheduler_info()["workers"])
            where = scheduler_address(scheduler) or "local cluster"
            tag = uuid.uuid4().hex[:8]
            futures = {client.submit(_call, fn, jobs[i], key=f"{label}-{tag}-{i}", pure=False): i
                       for i in todo}
            resumed = len(jobs) - len(todo)
            failed = 0
            say(bar(resumed, len(jobs), f"{label} on {n_workers} workers ({where})", failed=0))
            t_run, done = time.perf_counter(), 0
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    value, error, addr = fut.result()
                except Exception as exc:  # the worker died (KilledWorker) or the result was lost
                    value, error, addr = None, f"{type(exc).__name__}: {exc}", None
                outcome = Outcome(value, error, addr)
                outcomes[i] = book.record(keys[i], outcome) if book is not None else outcome
                done += 1
                failed += error is not None
                elapsed = time.perf_counter() - t_run
                say(bar(resumed + done, len(jobs), f"{label}, {elapsed:.0f} s elapsed",
                        failed=failed, eta_s=elapsed / done * (len(todo) - done)))
    finally:
        if book is not None:
            book.close()
    assert all(o is not None for o in outcomes)
    return Batch([o for o in outcomes if o is not None], n_workers, scheduler_address(scheduler),
                 time.perf_counter() - t0)


def _has_n_workers_arg(client: Any) -> bool:
    import inspect

    return "n_workers" in inspect.signature(client.scheduler_info).parameters


def run_summary(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """A job function: the summary of one closed-loop run of ``scenario`` (a dict)."""
    from biped_codegen.scenarios import run_scenario

    return run_scenario(dict(scenario)).summary


# -- the journal -------------------------------------------------------------------------------


def _plain(x: Any) -> Any:
    """``json.dumps``'s fallback: numpy scalars and arrays to Python, sets sorted, else
    TypeError (a value the journal cannot hold)."""
    if hasattr(x, "tolist"):  # numpy scalar or array
        return x.tolist()
    if isinstance(x, set | frozenset):
        return sorted(x, key=repr)
    raise TypeError(f"{type(x).__name__} is not JSON data")


def _fn_name(fn: Callable[[Any], Any]) -> str:
    """``module.qualname`` of a job function."""
    return f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', repr(fn))}"


def job_key(fn: Callable[[Any], Any], job: Any, library: Mapping[str, Any] | None = None,
            ) -> str:
    """The journal's key of ``fn(job)``: sha256 of the function's qualified name, the
    compiled ``library``'s manifest entries (:data:`MANIFEST_KEYS`) and the job as sorted
    JSON (tuples as lists). The same job gives the same key in every process."""
    try:
        text = json.dumps(job, sort_keys=True, default=_plain, separators=(",", ":"))
    except (TypeError, ValueError):  # not JSON data: its repr (stable for plain values)
        text = "repr:" + repr(job)
    head = json.dumps([_fn_name(fn), dict(library or {})], sort_keys=True, default=str)
    return hashlib.sha256(f"{head}\n{text}".encode()).hexdigest()


class Journal:
    """The outcomes of :func:`run_jobs` in a JSON-lines file, one line per outcome:
    ``{"key", "fn", "value", "error", "worker"}``. Opening it reads the successful outcomes
    already there (:attr:`done`, by key; failed ones are left out) and cuts a last line
    without its newline (a write that was killed); lines that do not parse are ignored
    (:attr:`unreadable`). :meth:`record` appends one outcome, flushed and fsynced."""

    def __init__(self, path: Path, fn: Callable[[Any], Any]) -> None:
        self.path = Path(path)
        self.fn = _fn_name(fn)
        self._fn = fn
        self._library = _client_manifest()
        self.done: dict[str, Outcome] = {}
        self.unreadable = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._created = not self.path.exists()
        self._fh: IO[bytes] = open(self.path, "a+b")
        self._read()

    def key(self, job: Any) -> str:
        """:func:`job_key` of this journal's function and the client's library."""
        return job_key(self._fn, job, self._library)

    def _read(self) -> None:
        self._fh.seek(0)
        data = self._fh.read()
        if data and not data.endswith(b"\n"):  # killed mid-write: drop the partial line
            data = data[:data.rfind(b"\n") + 1]
            self._fh.truncate(len(data))
        for line in data.decode("utf-8", errors="replace").splitlines():
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                outcome = Outcome(rec["value"], rec["error"], rec["worker"])
                key = rec["key"]
                if not isinstance(key, str):
                    raise TypeError("key")
            except (ValueError, TypeError, KeyError):
                self.unreadable += 1
                continue
            if outcome.error is None:
                self.done[key] = outcome

    def record(self, key: str, outcome: Outcome) -> Outcome:
        """Append ``outcome`` of the job ``key``; returns it as the journal holds it (its
        value's JSON round trip). A value that is not JSON data is kept as it is and its
        outcome not journalled (it runs again on a resume)."""
        try:
            line = json.dumps({"key": key, "fn": self.fn, "value": outcome.value,
                               "error": outcome.error, "worker": outcome.worker},
                              default=_plain)
        except (TypeError, ValueError):
            return outcome
        self._fh.write(line.encode() + b"\n")  # (append mode: at the end)
        self._fh.flush()
        os.fsync(self._fh.fileno())
        return Outcome(json.loads(line)["value"], outcome.error, outcome.worker)

    def close(self) -> None:
        """Close the file; remove it if this journal created it and wrote nothing."""
        self._fh.close()
        if self._created and self.path.exists() and self.path.stat().st_size == 0:
            self.path.unlink()


def journal_path(out: str | Path) -> Path:
    """The journal of a report written to the folder ``out``: ``<out>.journal.jsonl`` beside
    it (the folder itself is replaced atomically at the end)."""
    out = Path(out).resolve()
    return out.with_name(out.name + ".journal.jsonl")


def describe(batch: Batch) -> str:
    """``N runs on K workers (where) in T s, F failed``."""
    where = batch.scheduler or "local cluster"
    return (f"{len(batch.outcomes)} runs on {batch.workers} workers ({where}) in "
            f"{batch.wall_s:.1f} s, {batch.failed} failed")


__all__ = ["Batch", "ClusterError", "Journal", "Outcome", "describe", "job_key", "journal_path",
           "open_client", "preflight", "run_jobs", "run_summary", "scheduler_address",
           "worker_check"]
