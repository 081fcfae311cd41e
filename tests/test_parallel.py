"""The parallel runner on dask.distributed: a real `dask scheduler` with two `dask worker`
processes on 127.0.0.1 running `biped montecarlo`, serial equals cluster, the pre-flight check
refusing a worker without the library, an unreachable scheduler, the local cluster (one BLAS
thread per worker, a raising job recorded, the progress bar)."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from biped_codegen import cli
from biped_codegen.parallel import ClusterError, open_client, run_jobs, run_summary
from biped_codegen.scenarios import SCENARIOS

DASK = str(Path(sys.executable).parent / "dask")
TIMING = ("wall_s", "control_step_ms", "nmpc_ms")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs: list[subprocess.Popen]) -> None:
    """Stop the processes this test started (and their children, in their own sessions)."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 15
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(p.pid, signal.SIGKILL)  # the group of this process (its worker child)
        except (ProcessLookupError, PermissionError):
            pass
        p.wait()


def _start_cluster(n_workers: int, tmp: Path, env_extra: dict[str, str] | None = None,
                   ) -> tuple[str, list[subprocess.Popen], list[str]]:
    """A scheduler and ``n_workers`` single-threaded workers on free ports: (address,
    processes, worker addresses). Stops what it started if the cluster does not come up."""
    from distributed import Client

    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    procs: list[subprocess.Popen] = []
    logs = []
    try:
        log = open(tmp / "scheduler.log", "w")
        logs.append(log)
        procs.append(subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True))
        for i in range(n_workers):
            wport = _free_port()
            log = open(tmp / f"worker{i}.log", "w")
            logs.append(log)
            procs.append(subprocess.Popen(
                [DASK, "worker", addr, "--nworkers", "1", "--nthreads", "1",
                 "--host", "127.0.0.1", "--worker-port", str(wport), "--no-dashboard"],
                stdout=log, stderr=subprocess.STDOUT, env={**env, **(env_extra or {})},
                start_new_session=True))
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(addr, timeout=5) as c:
                    c.wait_for_workers(n_workers, timeout=max(1.0, deadline - time.monotonic()))
                    workers = sorted(c.scheduler_info(n_workers=-1)["workers"])
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        return addr, procs, workers
    except BaseException:
        _stop(procs)
        raise
    finally:
        for log in logs:
            log.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> Iterator[tuple[str, list[str]]]:
    addr, procs, workers = _start_cluster(2, tmp_path_factory.mktemp("dask"))
    try:
        yield addr, workers
    finally:
        _stop(procs)


def test_montecarlo_on_a_real_cluster_names_its_workers(cluster, tmp_path, capsys):
    addr, workers = cluster
    assert len(workers) == 2
    out = tmp_path / "mc"
    rc = cli.main(["montecarlo", "--base", "slow-disturbance", "--n", "4", "--seed", "7",
                   "--set", "t_max=1.0", "--scheduler", addr, "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads((out / "montecarlo.json").read_text())
    assert data["scheduler"] == addr and data["n"] == 4 and data["workers"] == 2
    assert len(data["runs"]) == 4
    for r in data["runs"]:
        assert r["error"] is None
        assert r["worker"] in workers
        assert r["scenario"]["t_max"] == 1.0
    assert "4/4" in captured.err  # the progress bar


def test_serial_equals_cluster(cluster):
    addr, workers = cluster
    scenario = {**SCENARIOS["slow-disturbance"], "name": "serial-vs-cluster", "t_max": 1.0}
    batch = run_jobs(run_summary, [scenario], scheduler=addr)
    (out,) = batch.outcomes
    assert out.ok and out.worker in workers
    direct = run_summary(scenario)

    def strip(s):
        return json.dumps({k: v for k, v in s.items() if k not in TIMING}, sort_keys=True)

    assert strip(out.value) == strip(direct)


def test_a_worker_without_the_library_stops_the_command(tmp_path, capsys):
    empty = tmp_path / "empty-generated"
    empty.mkdir()
    addr, procs, workers = _start_cluster(1, tmp_path, {"BIPED_GENERATED": str(empty)})
    try:
        out = tmp_path / "mc"
        rc = cli.main(["montecarlo", "--base", "slow-disturbance", "--n", "2",
                       "--set", "t_max=0.2", "--scheduler", addr, "--out", str(out),
                       "--quiet"])
        err = capsys.readouterr().err
    finally:
        _stop(procs)
    assert rc == 2
    assert "pre-flight" in err and workers[0] in err and "make codegen" in err
    assert "Traceback" not in err
    assert not out.exists()


def test_an_unreachable_scheduler_fails_fast_naming_it(tmp_path, capsys):
    addr = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    t0 = time.monotonic()
    rc = cli.main(["montecarlo", "--base", "slow-disturbance", "--n", "2", "--scheduler", addr,
                   "--out", str(tmp_path / "mc"), "--quiet"])
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert rc == 2 and elapsed < 10.0
    assert addr in err and "--scheduler" in err
    assert not (tmp_path / "mc").exists()


def test_the_scheduler_can_come_from_the_environment(monkeypatch):
    addr = f"tcp://127.0.0.1:{_free_port()}"
    monkeypatch.setenv("BIPED_SCHEDULER", addr)
    with pytest.raises(ClusterError, match=addr), open_client():
        pass


def test_local_cluster_records_failures_and_runs_one_blas_thread_per_worker():
    lines: list[str] = []
    batch = run_jobs(math.sqrt, [4.0, -1.0, 9.0], workers=2, progress=lines.append)
    assert batch.workers == 2 and batch.scheduler is None
    assert [o.value for o in batch.outcomes] == [2.0, None, 3.0]
    assert batch.outcomes[1].error.startswith("ValueError") and batch.failed == 1
    assert all(o.worker and o.worker.startswith("tcp://127.0.0.1:") for o in batch.outcomes)
    assert "3/3" in lines[-1] and "1 failed" in lines[-1] and "s left" in lines[-1]
    env = run_jobs(os.getenv, ["OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"],
                   workers=1)
    assert [o.value for o in env.outcomes] == ["1", "1", "1"]


def test_a_background_cluster_starts_while_the_caller_works_and_serves_run_jobs():
    from biped_codegen.parallel import BackgroundClient

    with BackgroundClient(workers=1) as cluster:
        here = math.fsum(range(1000))  # the caller's own work, while the cluster starts
        batch = run_jobs(math.sqrt, [16.0, 25.0], client=cluster.client())
        again = run_jobs(math.sqrt, [36.0], client=cluster.client())  # still open
    assert here == 499500.0
    assert [o.value for o in batch.outcomes] == [4.0, 5.0] and batch.workers == 1
    assert again.outcomes[0].value == 6.0
    assert cluster.client().status in ("closed", "closing")


def test_bad_worker_count_is_refused():
    with pytest.raises(ValueError, match="workers"):
        run_jobs(math.sqrt, [1.0], workers=0)


# -- the journal: an interrupted batch resumes -----------------------------------------------


def _logged_sqrt(job: dict) -> float:
    """A job function that notes each call in the file ``job["log"]`` (one line: its x)."""
    with open(job["log"], "a") as fh:
        fh.write(f"{job['x']}\n")
    return math.sqrt(job["x"])


def _shaped(job: dict) -> dict:
    """A job function returning a tuple, a numpy scalar and an infinity."""
    import numpy as np

    return {"pair": (job["x"], job["x"] + 1), "np": np.float64(job["x"]), "inf": math.inf}


def _calls(log: Path) -> list[float]:
    return [float(x) for x in log.read_text().split()] if log.exists() else []


def test_a_journal_is_reused_failures_run_again_and_other_jobs_do_not_match(tmp_path):
    from biped_codegen.parallel import Journal

    log, journal = tmp_path / "calls.txt", tmp_path / "out.journal.jsonl"
    jobs = [{"log": str(log), "x": x} for x in (4.0, -1.0, 9.0)]
    first = run_jobs(_logged_sqrt, jobs, workers=2, journal=journal)
    assert [o.value for o in first.outcomes] == [2.0, None, 3.0]
    assert sorted(_calls(log)) == [-1.0, 4.0, 9.0]
    lines = [json.loads(line) for line in journal.read_text().splitlines()]
    assert len(lines) == 3 and {r["worker"] for r in lines} <= {o.worker for o in first.outcomes}

    log.unlink()
    progress: list[str] = []
    more = [*jobs, {"log": str(log), "x": 16.0}]  # one job more, in a new batch
    second = run_jobs(_logged_sqrt, more, workers=1, journal=journal, progress=progress.append)
    assert sorted(_calls(log)) == [-1.0, 16.0]  # the failed and the new one, not 4 and 9
    assert [o.value for o in second.outcomes] == [2.0, None, 3.0, 4.0]
    assert second.outcomes[1].error.startswith("ValueError")
    # the reused outcomes name the workers of the first batch (a cluster since closed)
    assert [o.worker for o in second.outcomes[::2]] == [first.outcomes[0].worker,
                                                        first.outcomes[2].worker]
    assert f"resuming 2 of 4 runs from {journal}" in progress[0]
    assert "4/4" in progress[-1]

    log.unlink()
    other = run_jobs(math.sqrt, [4.0, 9.0], workers=1, journal=journal)  # other fn, other jobs
    changed = run_jobs(_logged_sqrt, [{"log": str(log), "x": 25.0}], workers=1, journal=journal)
    assert [o.value for o in other.outcomes] == [2.0, 3.0]
    assert [o.value for o in changed.outcomes] == [5.0] and _calls(log) == [25.0]
    book = Journal(journal, _logged_sqrt)
    book.close()
    # sqrt 4, 9 and _logged_sqrt 4, 9, 16, 25 (not -1: it failed, twice)
    assert book.unreadable == 0 and len(book.done) == 6


def test_a_truncated_last_line_is_ignored_and_cut(tmp_path):
    log, journal = tmp_path / "calls.txt", tmp_path / "out.journal.jsonl"
    jobs = [{"log": str(log), "x": x} for x in (4.0, 9.0)]
    run_jobs(_logged_sqrt, jobs[:1], workers=1, journal=journal)
    whole = journal.read_text()
    journal.write_text(whole + whole[:len(whole) // 2])  # killed while writing a second line
    log.unlink()
    progress: list[str] = []
    again = run_jobs(_logged_sqrt, jobs, workers=1, journal=journal, progress=progress.append)
    assert [o.value for o in again.outcomes] == [2.0, 3.0] and _calls(log) == [9.0]
    assert f"resuming 1 of 2 runs from {journal}" in progress[0]
    lines = journal.read_text().splitlines()
    assert len(lines) == 2 and all(json.loads(line)["error"] is None for line in lines)


def test_journalled_values_are_their_json_round_trip_fresh_or_resumed(tmp_path):
    journal = tmp_path / "out.journal.jsonl"
    fresh = run_jobs(_shaped, [{"x": 1.5}], workers=1, journal=journal)
    resumed = run_jobs(_shaped, [{"x": 1.5}], workers=1, journal=journal)
    want = {"pair": [1.5, 2.5], "np": 1.5, "inf": math.inf}
    assert fresh.outcomes[0].value == want and type(fresh.outcomes[0].value["np"]) is float
    assert resumed.outcomes[0].value == want
    assert run_jobs(_shaped, [{"x": 1.5}], workers=1).outcomes[0].value["pair"] == (1.5, 2.5)


def test_the_job_key_is_stable_and_names_the_whole_job():
    from biped_codegen.parallel import job_key

    a = {"name": "x", "t_max": 1.0, "disturbances": [{"type": "Push", "t": 2.0}]}
    b = {"disturbances": [{"t": 2.0, "type": "Push"}], "t_max": 1.0, "name": "x"}
    assert job_key(run_summary, a) == job_key(run_summary, b)  # key order does not matter
    assert job_key(run_summary, a) != job_key(run_summary, {**a, "t_max": 1.5})
    assert job_key(run_summary, a) != job_key(math.sqrt, a)
    assert job_key(run_summary, a) != job_key(run_summary, a, {"source_hash": "other"})
    assert job_key(run_summary, ("n", a)) == job_key(run_summary, ["n", a])


REPORTS = ("push-sweep", "family", "plants", "montecarlo", "neighbourhood", "departures")


@pytest.mark.parametrize("command", REPORTS)
def test_every_report_names_its_journal_and_takes_fresh(command, capsys):
    assert cli.main([command, "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--fresh" in out and "<out>.journal.jsonl" in out and "interrupted" in out
