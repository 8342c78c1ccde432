"""Dask distributed as the sweep engine (``--backend dask``).

Workers declare a ``GPU`` resource and every job asks for one, so a worker runs
one cell at a time and its GL context and Mitsuba's kernel cache stay warm
between cells.  Without ``--scheduler`` a local cluster on 127.0.0.1 is started
with one worker process per GPU (or ``--workers`` on a machine without one), each
bound to its own device through :mod:`caustics.devices`: ``CUDA_VISIBLE_DEVICES``
for Mitsuba and ``CAUSTICS_EGL_DEVICE`` for the GL context (EGL ignores the former).

On a SLURM or PBS cluster (dask-jobqueue), start the scheduler and workers there
and pass its address::

    from dask_jobqueue import SLURMCluster
    cluster = SLURMCluster(cores=8, memory="64GB", processes=1, job_extra_directives=["--gres=gpu:1"],
                           worker_extra_args=["--resources", "GPU=1"],
                           job_script_prologue=["source /path/to/harness/.venv/bin/activate",
                                                "export CAUSTICS_BIND_GPU=auto"])
    cluster.scale(jobs=4)
    print(cluster.scheduler_address)     # -> caustics sweep gpu --backend dask --scheduler tcp://...

(``PBSCluster`` takes the same arguments with ``resource_spec="select=1:ngpus=1"``.)
With ``CAUSTICS_BIND_GPU=auto`` each job binds EGL to the GPU its scheduler gave it.
"""
from __future__ import annotations

from caustics import devices
from caustics.errors import InputError


class DaskEngine:
    def __init__(self, workers: int = 1, scheduler: str | None = None, timeout_s: float = 60.0):
        from dask.distributed import Client, LocalCluster, Nanny, SpecCluster, Scheduler
        self._cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout=timeout_s)
            except (OSError, ValueError, TypeError) as e:  # unreachable, refused, or not an address
                raise InputError(f"--scheduler: cannot connect to '{scheduler}': {' '.join(str(e).split())}")
            return
        gpus = devices.list_gpus()
        if gpus:
            specs = {}
            for g in gpus:
                specs[f"gpu{g['index']}"] = {"cls": Nanny, "options": {
                    "nthreads": 1, "resources": {"GPU": 1}, "env": devices.binding_env(g),
                    "host": "127.0.0.1"}}
            self._cluster = SpecCluster(workers=specs, scheduler={"cls": Scheduler, "options": {
                "host": "127.0.0.1", "dashboard_address": None}}, silence_logs=40)
        else:
            self._cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                                         host="127.0.0.1", dashboard_address=None, resources={"GPU": 1},
                                         silence_logs=40)
        self.client = Client(self._cluster, timeout=timeout_s)

    def map(self, fn, items):
        from dask.distributed import as_completed
        futs = [self.client.submit(fn, it, resources={"GPU": 1}, pure=False) for it in items]
        for f in as_completed(futs):
            yield f.result()

    def close(self):
        try:
            self.client.close(timeout=30)
        finally:
            if self._cluster is not None:
                self._cluster.close(timeout=30)
