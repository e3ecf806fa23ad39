"""GPU-aware scheduling: each training stage declares its GPUs; the local runner pins trainings to distinct
CUDA_VISIBLE_DEVICES and never oversubscribes; under Dask, trainings carry the GPU resource and land only on
workers that declare it (a real scheduler and two workers; the GPU is a resource name on this CPU machine);
Dask workers are given the flow's Prefect server; a work_dir that is a URL is refused."""

from __future__ import annotations

import os
import threading
import time

import pytest

from tgm.config import load_config
from tgm.core.stage import Stage
from tgm_flows.common import GpuLeases, local_work_dir, run_isolated, stage_gpus, use_embedded_prefect

use_embedded_prefect()          # before prefect is imported: the project's ephemeral server settings


def _cfg(**train) -> dict:
    cfg = load_config("smoke", "full").model_dump(mode="json")
    cfg["train"].update(train)
    return cfg


def test_a_training_stage_declares_its_gpus(monkeypatch):
    assert stage_gpus("train", _cfg(device="cuda", devices=2)) == 2
    assert stage_gpus("train", _cfg(device="cpu", devices=2)) == 0
    assert stage_gpus("evaluate", _cfg(device="cuda")) == 0
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    assert stage_gpus("train", _cfg(device="auto")) == 0            # auto on a machine without GPUs: the CPU
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")
    assert stage_gpus("train", _cfg(device="auto")) == 1


def test_local_leases_pin_distinct_gpus_and_never_oversubscribe():
    leases = GpuLeases(["0", "1"])
    held, peak, lock = [], [0], threading.Lock()

    def train():
        ids = leases.acquire(1)
        with lock:
            held.append(ids[0])
            live = held.copy()
            peak[0] = max(peak[0], len(live))
            assert len(set(live)) == len(live)                    # two trainings never share a GPU
        time.sleep(0.05)
        with lock:
            held.remove(ids[0])
        leases.release(ids)

    threads = [threading.Thread(target=train) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert peak[0] == 2 and not held
    with pytest.raises(RuntimeError, match="needs 3 GPUs but this machine shows 2"):
        leases.acquire(3)


def test_an_isolated_stage_sees_only_its_leased_gpu(monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "3")
    assert run_isolated(os.getenv, "CUDA_VISIBLE_DEVICES", gpus=1) == "3"
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    with pytest.raises(RuntimeError, match="needs 1 GPUs but this machine shows 0"):
        run_isolated(os.getenv, "CUDA_VISIBLE_DEVICES", gpus=1)


def test_a_work_dir_that_is_a_url_is_refused(tmp_path):
    for url in ("s3://b/w", "s3:/b/w", "gs://bucket/x", "file:///tmp/w"):   # typer's Path makes s3:/b/w
        with pytest.raises(ValueError, match="object stores are not supported"):
            local_work_dir(url)
    assert local_work_dir(tmp_path / "w") == tmp_path / "w" and str(local_work_dir("rel/w")) == "rel/w"


def _where(cfg, inputs, out, **options) -> dict:
    from distributed import get_worker

    return {"worker": get_worker().name}


@pytest.mark.integration
def test_under_dask_trainings_land_only_on_the_gpu_worker(tmp_path):
    from distributed import Scheduler, SpecCluster, Worker
    from prefect import flow
    from prefect_dask import DaskTaskRunner

    from tgm_flows.tasks import submit_stage

    workers = {"gpu": {"cls": Worker, "options": {"nthreads": 2, "name": "gpu", "resources": {"GPU": 1}}},
               "cpu": {"cls": Worker, "options": {"nthreads": 2, "name": "cpu"}}}
    train, evaluate = Stage("train", _where, ("train",)), Stage("evaluate", _where, ("train",))
    with SpecCluster(scheduler={"cls": Scheduler, "options": {"dashboard_address": None}}, workers=workers) as cl:
        @flow(task_runner=DaskTaskRunner(address=cl.scheduler_address))
        def study():
            futs = [submit_stage(train, _cfg(device="cuda"), {}, tmp_path / f"t{i}", f"t{i}", False)
                    for i in range(4)]
            futs += [submit_stage(evaluate, _cfg(device="cuda"), {}, tmp_path / f"e{i}", f"e{i}", False)
                     for i in range(6)]
            return [f.result()[0] for f in futs]

        ms = study()
    assert [m["worker"] for m in ms[:4]] == ["gpu"] * 4
    assert {m["worker"] for m in ms[4:]} <= {"gpu", "cpu"}


@pytest.mark.integration
def test_dask_workers_get_the_flows_prefect_server_or_the_run_is_refused(monkeypatch):
    from distributed import Client, LocalCluster

    from tgm_flows.common import make_task_runner

    from distributed.utils import get_ip

    host = get_ip()          # the machine's outward address: a worker "on another host" than 127.0.0.1
    if host.startswith("127."):
        pytest.skip("this machine has no address but the loopback one")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None, host=host,
                      env={"PREFECT_API_URL": ""}) as cl:
        spec = "dask://" + cl.scheduler_address.split("://", 1)[1]
        monkeypatch.delenv("PREFECT_API_URL", raising=False)
        with pytest.raises(ValueError, match="no PREFECT_API_URL and neither has this flow"):
            make_task_runner(spec, 1)
        monkeypatch.setenv("PREFECT_API_URL", "http://10.0.0.5:4200/api")
        make_task_runner(spec, 1)
        with Client(cl.scheduler_address) as c:
            assert set(c.run(os.environ.get, "PREFECT_API_URL").values()) == {"http://10.0.0.5:4200/api"}
