"""Executors: where the runs of a campaign execute. One interface, three backends.

``Executor.imap(specs)`` yields ``(spec_dict, record)`` as runs finish, in completion order
(the store files records by key, so order never matters). ``record`` is None when the worker
itself was lost (process killed, node lost); the runner records nothing for it, so
``--resume`` runs it again.

* ``serial``: in this process, one after another (debugging, reference results);
* ``local``: a process pool over this machine's cores (the default);
* ``ray``: Ray tasks, on a local Ray instance or an existing cluster (``address``).
"""

from __future__ import annotations

import os
import socket
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from typing import Any

from mjformation.campaign.worker import execute_spec
from mjformation.core.errors import MjformationError

EXECUTORS = ("serial", "local", "ray")


class Executor(ABC):
    """Runs spec dicts through :func:`execute_spec`; ``running`` counts runs in flight."""

    name = ""
    running = 0

    def __init__(self, run_dir: str | None = None):
        self.run_dir = run_dir

    @abstractmethod
    def imap(self, specs: Sequence[dict[str, Any]]) -> Iterator[tuple[dict, dict | None]]: ...

    def close(self) -> None:
        """Release workers (idempotent)."""


class SerialExecutor(Executor):
    name = "serial"

    def imap(self, specs):
        for spec in specs:
            self.running = 1
            yield spec, execute_spec(spec, self.run_dir)
        self.running = 0


class LocalExecutor(Executor):
    """A process pool (spawn: no inherited GL or solver state) of ``workers`` processes.

    A worker that dies (killed, out of memory) breaks the pool: the runs still in flight are
    reported lost (record None) once, the pool is rebuilt and the remaining runs go on.
    """

    name = "local"

    def __init__(self, run_dir: str | None = None, workers: int | None = None):
        super().__init__(run_dir)
        self.workers = workers or os.cpu_count() or 1
        self.pool: ProcessPoolExecutor | None = None

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"))

    def imap(self, specs):
        pending = list(specs)
        self.pool = self._new_pool()
        futures: dict = {}
        try:
            while pending or futures:
                while pending and len(futures) < 2 * self.workers:
                    spec = pending.pop(0)
                    futures[self.pool.submit(execute_spec, spec, self.run_dir)] = spec
                self.running = min(len(futures), self.workers)
                done, _ = wait(list(futures), return_when=FIRST_COMPLETED)
                broken = False
                for fut in done:
                    spec = futures.pop(fut)
                    try:
                        yield spec, fut.result()
                    except BrokenProcessPool:
                        broken = True
                        yield spec, None
                if broken:  # every future of a broken pool fails: report them lost
                    for spec in list(futures.values()):
                        yield spec, None
                    futures.clear()
                    self.pool.shutdown(wait=False, cancel_futures=True)
                    self.pool = self._new_pool()
        finally:
            self.running = 0
            self.close()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None


class RayExecutor(Executor):
    """Ray tasks: ``address`` None starts a local instance with ``workers`` CPUs; otherwise
    joins the cluster at ``address`` (e.g. ``ray://head:10001`` or ``auto``). Every worker
    node needs mjformation installed in the same version (see the README)."""

    name = "ray"

    def __init__(self, run_dir: str | None = None, workers: int | None = None,
                 address: str | None = None):
        super().__init__(run_dir)
        try:
            import ray  # optional dependency (the ray extra): imported only when used
        except ImportError:
            raise MjformationError("the ray executor needs the optional Ray extra: "
                                   "pip install 'mjformation[ray]'") from None
        self.ray = ray
        self.started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "configure_logging": False}
            if address:
                _check_reachable(address)
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=workers or os.cpu_count() or 1, **kwargs)
            self.started = True
        self.remote = ray.remote(num_cpus=1, max_retries=0)(execute_spec)

    def imap(self, specs):
        ray = self.ray
        refs = {self.remote.remote(spec, self.run_dir): spec for spec in specs}
        try:
            while refs:
                self.running = len(refs)
                ready, _ = ray.wait(list(refs), num_returns=1)
                for ref in ready:
                    spec = refs.pop(ref)
                    try:
                        yield spec, ray.get(ref)
                    except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                            ray.exceptions.RayTaskError, ray.exceptions.TaskCancelledError):
                        yield spec, None
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)
            self.running = 0

    def close(self) -> None:
        if self.started and self.ray.is_initialized():
            self.ray.shutdown()
            self.started = False


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast with a clear error when a Ray address does not answer (ray.init would retry
    for minutes). ``auto`` and addresses without a port are left to Ray."""

    target = address.split("://", 1)[-1]
    if address == "auto" or ":" not in target:
        return
    host, _, port = target.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as exc:
        raise MjformationError(f"no Ray cluster answers at {address!r} ({exc}); start one "
                               "with `ray start --head` or check --address") from None


def make_executor(name: str, run_dir: str | None = None, workers: int | None = None,
                  address: str | None = None) -> Executor:
    if name == "serial":
        return SerialExecutor(run_dir)
    if name == "local":
        return LocalExecutor(run_dir, workers)
    if name == "ray":
        return RayExecutor(run_dir, workers, address)
    raise MjformationError(f"unknown executor {name!r}; choose one of {', '.join(EXECUTORS)}")
