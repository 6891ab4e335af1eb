"""Where jobs run: this process, a local process pool, or a Dask cluster.

Each executor's ``run(tasks, out, on_records)`` takes (job, skip) pairs and calls ``on_records`` in
the coordinating process with each job's sample records as they arrive; only the coordinator writes
the journal. The renderer already uses all cores through Dr.Jit's thread pool, so N local worker
processes each get ``cores // N`` Dr.Jit threads (``drjit.set_thread_count``): N x all-cores would
oversubscribe the machine.

Dask is optional (``pip install simscatter[distributed]``) and imported only by :class:`DaskExecutor`.
"""
from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from .worker import run_job

#: how often a job whose worker died is sent again
RETRIES = 2


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 1


def threads_per_worker(workers: int) -> int:
    return max(1, cores() // max(1, workers))


def _failed(job, skip, error: str) -> list[dict]:
    return [{"name": s.name, "status": "failed", "files": {}, "seconds": 0.0, "error": error,
             "pid": 0, "host": ""} for s in job.samples if s.name not in skip]


class InProcess:
    """Jobs one after the other in this process (Dr.Jit's default threads unless ``threads``); a
    record is journaled as each sample lands."""
    name = "in-process"

    def __init__(self, threads: int | None = None, fn=run_job):
        self.threads, self.fn = threads, fn
        self.workers = 1

    def run(self, tasks, out, on_records):
        for job, skip in tasks:
            self.fn(job, str(out), skip, self.threads, on_sample=lambda r: on_records([r]))


#: thread-pool sizes of the numeric libraries; Dask's nanny sets the first three to 1 in its workers
_THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")


#: how often a pool worker checks that its coordinator is still alive [s]
PARENT_POLL_S = 0.5


def _exit_with_parent(parent: int) -> None:
    """End this worker when the coordinator is gone (kill -9 included: nothing tells the pool's
    processes, which otherwise render on and hold the resource tracker alive)."""
    import threading
    import time

    def watch():
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)
    threading.Thread(target=watch, name="simscatter-parent-watch", daemon=True).start()


def _init_worker(threads: int, parent: int) -> None:
    from ..simulate import set_threads
    _exit_with_parent(parent)
    set_threads(threads)


class ProcessPool:
    """``workers`` spawned processes on this machine, ``cores // workers`` Dr.Jit threads each. A
    job whose process died (the pool breaks) is sent again to a fresh pool, up to RETRIES times."""
    name = "process pool"

    def __init__(self, workers: int, threads: int | None = None, fn=run_job):
        self.workers, self.fn = workers, fn
        self.threads = threads or threads_per_worker(workers)

    def run(self, tasks, out, on_records):
        # numpy/numba thread pools in the workers (the Mie tables) too: set before the children start
        saved = {k: os.environ.get(k) for k in _THREAD_ENV}
        os.environ.update({k: str(self.threads) for k in _THREAD_ENV})
        try:
            self._run(tasks, out, on_records)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def _run(self, tasks, out, on_records):
        import multiprocessing
        pending = list(tasks)
        for attempt in range(RETRIES + 1):
            if not pending:
                return
            broken = []
            with ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                     initializer=_init_worker, initargs=(self.threads, os.getpid())) as pool:
                futs = {pool.submit(self.fn, job, str(out), skip, self.threads): (job, skip) for job, skip in pending}
                for fut in as_completed(futs):
                    job, skip = futs[fut]
                    try:
                        on_records(fut.result())
                    except BrokenProcessPool:
                        broken.append((job, skip))
                    except Exception as exc:
                        on_records(_failed(job, skip, f"{type(exc).__name__}: {exc}"))
            pending = broken
        for job, skip in pending:
            on_records(_failed(job, skip, f"worker process died {RETRIES + 1} times"))


class DaskExecutor:
    """Jobs as Dask tasks: on the cluster at ``scheduler`` (workers must see the output folder at the
    same path), or on a LocalCluster of ``workers`` processes with one task thread each. Tasks are
    submitted with ``retries``; a task whose worker dies is rescheduled by the scheduler."""
    name = "dask"

    def __init__(self, workers: int | None = None, scheduler: str | None = None, threads: int | None = None,
                 fn=run_job):
        self.scheduler, self.fn = scheduler, fn
        self.workers = workers or 1
        self.threads = threads if threads or scheduler else threads_per_worker(self.workers)

    def run(self, tasks, out, on_records):
        try:
            from dask.distributed import Client, LocalCluster
            from dask.distributed import as_completed as dask_completed
        except ImportError:
            from ..config import SpecError
            raise SpecError("Dask is not installed: pip install 'simscatter[distributed]'") from None
        cluster = None
        if self.scheduler:
            client = Client(self.scheduler, timeout="30s")
        else:
            cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=":0")
            client = Client(cluster)
        try:
            futs = {}
            for job, skip in tasks:
                f = client.submit(self.fn, job, str(out), skip, self.threads, retries=RETRIES, pure=False,
                                  key=f"simscatter-{job.key}-{os.getpid()}")
                futs[f.key] = (f, job, skip)
            for f in dask_completed([v[0] for v in futs.values()]):
                _, job, skip = futs[f.key]
                try:
                    on_records(f.result())
                except Exception as exc:  # KilledWorker after the retries, or an error in the task
                    on_records(_failed(job, skip, f"{type(exc).__name__}: {exc}"))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
