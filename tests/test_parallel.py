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
