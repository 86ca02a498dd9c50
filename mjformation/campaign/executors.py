"""Executors: where the runs of a campaign execute. One interface, three backends.

``Executor.imap(specs)`` yields ``(spec_dict, record)`` as runs finish, in completion order
(the store files records by key, so order never matters). ``record`` is None when the worker
itself was lost (process killed, node lost); the runner records nothing for it, so
``--resume`` runs it again.

* ``serial``: in this process, one after another (debugging, reference results);
* ``local``: a process pool over this machine's cores (the default);
* ``ray``: Ray tasks, on a local Ray instance or an existing cluster (``address``).

Local workers die with their parent (:mod:`.lifeline`: a parent-death signal and a watchdog),
so a killed campaign never leaves workers running and holding its stdout; they leave Ctrl-C
to the parent, which then stops the pool (``close`` terminates the runs in flight).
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

from mjformation.campaign.lifeline import die_with_parent
from mjformation.campaign.worker import execute_spec
from mjformation.core.errors import MjformationError, ScenarioError

EXECUTORS = ("serial", "local", "ray")


def check_executor_args(name: str, workers: int | None = None,
                        address: str | None = None) -> None:
    """Refuse an unknown executor, a worker count that is not a positive integer, and an
    address that is not ``auto``, ``host:port`` or ``ray://host:port`` or that is given
    without the ray executor (every executor but ray would ignore it)."""
    if name not in EXECUTORS:
        raise ScenarioError(f"unknown executor; choose one of {', '.join(EXECUTORS)}",
                            "<cli>", "--executor", name)
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool)
                                or workers < 1):
        raise ScenarioError("must be a positive integer", "<cli>", "--workers", workers)
    if address is None:
        return
    if name != "ray":
        raise ScenarioError(f"joins a Ray cluster: only with --executor ray (not {name})",
                            "<cli>", "--address", address)
    if address == "auto":
        return
    target = address.removeprefix("ray://")
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536 or "/" in target:
        raise ScenarioError("must be auto, host:port or ray://host:port (e.g. "
                            "127.0.0.1:6379 or ray://head:10001)", "<cli>", "--address", address)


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
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                   initializer=die_with_parent, initargs=(os.getpid(),))

    def imap(self, specs):
        pending = list(specs)
        self.pool = self._new_pool()
        futures: dict = {}
        finished = False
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
                    self.close()
                    self.pool = self._new_pool()
            finished = True
        finally:
            self.running = 0
            self.close(graceful=finished)

    def close(self, graceful: bool = False) -> None:
        """Shut the pool down: idle workers exit (``graceful``), else every worker still
        alive is terminated (Ctrl-C, an error in the caller, a broken pool)."""
        pool, self.pool = self.pool, None
        if pool is None:
            return
        if graceful:
            pool.shutdown(wait=True, cancel_futures=True)
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)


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
                try:
                    ray.init(address=address, **kwargs)
                except Exception as exc:  # Ray raises several types; the reason is one line
                    raise ScenarioError(f"cannot join a Ray cluster: {_first_line(exc)}",
                                        "<cli>", "--address", address) from None
            else:  # "local": a new instance on this machine, whatever RAY_ADDRESS says
                ray.init(address="local", num_cpus=workers or os.cpu_count() or 1, **kwargs)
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


def _first_line(exc: BaseException, limit: int = 200) -> str:
    text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    return text if len(text) <= limit else text[:limit] + "..."


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast with a clear error when a Ray address does not answer (ray.init would retry
    for minutes). ``auto`` is left to Ray (it looks for a cluster on this machine)."""

    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"no Ray cluster answers there ({_first_line(exc)}); start one "
                            "with `ray start --head` or check --address", "<cli>",
                            "--address", address) from None


def make_executor(name: str, run_dir: str | None = None, workers: int | None = None,
                  address: str | None = None) -> Executor:
    check_executor_args(name, workers, address)
    if name == "serial":
        return SerialExecutor(run_dir)
    if name == "local":
        return LocalExecutor(run_dir, workers)
    if name == "ray":
        return RayExecutor(run_dir, workers, address)
    raise MjformationError(f"unknown executor {name!r}; choose one of {', '.join(EXECUTORS)}")
