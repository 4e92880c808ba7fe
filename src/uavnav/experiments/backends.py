"""Where the jobs of a reproduction or a sweep run: local worker processes or Ray tasks.

Both backends run the same worker function on the same jobs, and the worker writes the same
run folders; :func:`drive` is the one loop that submits the jobs, waits for them, calls back
for progress once a second and, on an error or Ctrl-C, cancels what has not finished.

- :class:`LocalBackend`: a :class:`~concurrent.futures.ProcessPoolExecutor` on this machine.
- :class:`RayBackend`: one Ray task per job (``ray.remote(num_cpus=cpus_per_trial)``) on the
  cluster at ``address``, or on a local Ray instance started for the run
  (``ray.init(num_cpus=workers)``). The tasks write their run folders themselves, so on a
  multi-node cluster the output folder must be on a filesystem every node mounts at the same
  path, and uavnav must be installed on every node. Ray is imported only here, and only
  when this backend is used (``pip install "uavnav[ray]"``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Protocol

BACKENDS = ("local", "ray")
RAY_MISSING = 'the ray backend needs Ray, which is not installed: pip install "uavnav[ray]"'


class Backend(Protocol):
    """What :func:`drive` needs of a place to run jobs."""

    name: str

    @property
    def slots(self) -> int:
        """How many jobs run at once (the plan splits the work into at least this many)."""

    def start(self, fn: Callable[[Any], Any], n_jobs: int) -> None: ...

    def submit(self, job: Any) -> Any: ...

    def wait(self, pending: set, timeout: float) -> tuple[set, set]:
        """``(done, still pending)`` after at most ``timeout`` seconds."""

    def result(self, handle: Any) -> Any:
        """The job's return value; its exception if it failed."""

    def cancel(self, pending: set) -> None: ...

    def close(self) -> None: ...


class LocalBackend:
    """Worker processes on this machine."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        workers = workers if workers is not None else (os.cpu_count() or 1)
        if workers < 1:
            raise ValueError(f"--workers: must be at least 1, got {workers}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None
        self._fn: Callable[[Any], Any] | None = None

    @property
    def slots(self) -> int:
        return self.workers

    def start(self, fn: Callable[[Any], Any], n_jobs: int) -> None:
        self._fn = fn
        self._pool = ProcessPoolExecutor(max_workers=max(1, min(self.workers, n_jobs)))

    def submit(self, job: Any) -> Any:
        return self._pool.submit(self._fn, job)

    def wait(self, pending: set, timeout: float) -> tuple[set, set]:
        done, rest = wait(pending, timeout=timeout, return_when=FIRST_COMPLETED)
        return set(done), set(rest)

    def result(self, handle: Any) -> Any:
        return handle.result()

    def cancel(self, pending: set) -> None:
        for future in pending:
            future.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def import_ray():
    """The ``ray`` module, or a one-line error saying how to install it."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(RAY_MISSING) from None
    return ray


class RayBackend:
    """One Ray task per job, on a cluster (``address``) or on a local Ray instance."""

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        workers: int | None = None,
        cpus_per_trial: float = 1.0,
    ) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"--workers: must be at least 1, got {workers}")
        if not cpus_per_trial > 0:
            raise ValueError(f"--cpus-per-trial: must be positive, got {cpus_per_trial}")
        self.address = address
        self.workers = workers
        self.cpus_per_trial = float(cpus_per_trial)
        self._ray = None
        self._started = False  # whether this backend started Ray (and so shuts it down)
        self._remote = None

    def _connect(self):
        if self._ray is not None:
            return self._ray
        ray = import_ray()
        if not ray.is_initialized():
            if self.address:
                ray.init(address=self.address)
            else:
                ray.init(num_cpus=self.workers or os.cpu_count() or 1, include_dashboard=False)
            self._started = True
        self._ray = ray
        return ray

    @property
    def slots(self) -> int:
        if self.workers is not None:
            return self.workers
        cpus = self._connect().cluster_resources().get("CPU", 1.0)
        return max(1, int(cpus // self.cpus_per_trial))

    def start(self, fn: Callable[[Any], Any], n_jobs: int) -> None:
        ray = self._connect()
        self._remote = ray.remote(num_cpus=self.cpus_per_trial)(fn)

    def submit(self, job: Any) -> Any:
        return self._remote.remote(job)

    def wait(self, pending: set, timeout: float) -> tuple[set, set]:
        ray = self._ray
        done, rest = ray.wait(list(pending), num_returns=1, timeout=timeout)
        if done and rest:  # collect every other task that is ready too
            more, rest = ray.wait(rest, num_returns=len(rest), timeout=0)
            done += more
        return set(done), set(rest)

    def result(self, handle: Any) -> Any:
        return self._ray.get(handle)

    def cancel(self, pending: set) -> None:
        for ref in pending:
            self._ray.cancel(ref, force=True)

    def close(self) -> None:
        if self._started and self._ray is not None:
            self._ray.shutdown()
        self._ray, self._started, self._remote = None, False, None


def make_backend(
    name: str,
    workers: int | None = None,
    address: str | None = None,
    cpus_per_trial: float | None = None,
) -> Backend:
    """The backend called ``name`` (local or ray), checked before any work starts."""
    if name == "local":
        given = [f for f, v in (("--address", address), ("--cpus-per-trial", cpus_per_trial)) if v]
        if given:
            raise ValueError(f"{', '.join(given)}: only with --backend ray")
        return LocalBackend(workers)
    if name == "ray":
        import_ray()  # a missing Ray fails here, before any run
        return RayBackend(address, workers, 1.0 if cpus_per_trial is None else cpus_per_trial)
    raise ValueError(f"--backend: must be one of {', '.join(BACKENDS)}; got {name!r}")


def drive(
    backend: Backend,
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    on_tick: Callable[[], None] | None = None,
    interval: float = 1.0,
) -> None:
    """Run ``fn(job)`` for every job on ``backend``; ``on_tick()`` after each wait (about once
    a second). A failed job stops the whole run with its error; then, as on Ctrl-C, the jobs
    that have not finished are cancelled."""
    if not jobs:
        return
    pending: set = set()
    backend.start(fn, len(jobs))
    try:
        for job in jobs:
            pending.add(backend.submit(job))
        while pending:
            done, pending = backend.wait(pending, interval)
            for handle in done:
                backend.result(handle)  # raises the job's error
            if on_tick is not None:
                on_tick()
    except BaseException:
        backend.cancel(pending)
        raise
    finally:
        backend.close()
