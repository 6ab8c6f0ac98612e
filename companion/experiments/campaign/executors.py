"""Where a campaign's runs execute: a ``concurrent.futures.Executor``, ``local`` =
``ProcessPoolExecutor`` (spawned workers), ``dask`` = a ``dask.distributed`` client's executor (a
LocalCluster on 127.0.0.1, or the scheduler given). The runner's submit / ``as_completed`` path
is the same for both. Workers run BLAS single-threaded.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from concurrent.futures import Executor

from infotrack.config import UserError

log = logging.getLogger(__name__)

BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _single_blas_threads() -> Iterator[None]:
    """BLAS at one thread in every worker started inside (spawned workers read it at import)."""
    old = {k: os.environ.get(k) for k in BLAS_ENV}
    os.environ.update(dict.fromkeys(BLAS_ENV, "1"))
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _exit_with_parent(parent_pid: int) -> None:
    """Pool worker initializer: exit when the campaign process is gone (killed without its
    process group), instead of running orphaned."""
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


@contextlib.contextmanager
def open_executor(kind: str, workers: int, scheduler: str | None = None) -> Iterator[Executor]:
    """A ``concurrent.futures.Executor``: ``local`` = ProcessPoolExecutor of spawned workers;
    ``dask`` = a distributed Client's executor on ``scheduler`` or on a LocalCluster of ``workers``
    single-threaded processes on 127.0.0.1 (no dashboard)."""
    if kind == "local":
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # held while the pool lives: it spawns its workers on demand (at submit), not here
        with _single_blas_threads():
            ex = ProcessPoolExecutor(
                workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_exit_with_parent,
                initargs=(os.getpid(),),
            )
            try:
                yield ex
            except BaseException:  # interrupted: stop the runs in progress, not wait for them
                for proc in list((getattr(ex, "_processes", None) or {}).values()):
                    proc.terminate()
                ex.shutdown(wait=False, cancel_futures=True)
                raise
            ex.shutdown(wait=True)
        return
    if kind != "dask":
        raise UserError(f"--executor: must be local or dask, got {kind!r}")
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UserError(
            "--executor dask: dask.distributed is not installed (pip install 'infotrack[dask]')"
        ) from None
    if not log.isEnabledFor(logging.DEBUG):  # its INFO lines would bury the progress bar
        logging.getLogger("distributed").setLevel(logging.WARNING)
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            with _single_blas_threads():
                cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    # its HTTP endpoint (health, metrics) on a free port of 127.0.0.1, not 8787
                    scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                    env=dict.fromkeys(BLAS_ENV, "1"),
                )
            stack.callback(cluster.close)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise UserError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        stack.callback(client.close)
        yield client.get_executor(pure=False)  # closing the client drops unfinished tasks
