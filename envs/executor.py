"""Where a fan-out's trials run: in this process, in local worker processes, or on Ray.

Every fan-out (the scenarios' sweeps and the paper report, the per-gait maps, evaluation, the
rules' tuning, multi-seed training) hands its trials to :func:`run_trials` with an
:class:`ExecutorSpec`:

- ``workers=1``: serially, in this process;
- ``workers=N`` (default: one per core): N forked local processes;
- ``ray=True``: an embedded Ray instance (``ray.init(address="local", num_cpus=…)``) started
  and shut down around the command; ``ray_address="HOST:PORT"``: an existing cluster. Only then
  is Ray imported (``pip install -e ".[ray]"``).

The trial contract: a module-level function of one picklable argument that builds its
simulation inside the call and returns a small ``dict``. Results come back in submission order,
the same on every executor for the same inputs (every trial seeds its own simulation; nothing
is shared between trials). A trial that raises becomes a *failed record* (:func:`failed`:
``{"failed": True, "error_type": …, "error": …, "trial_index": …}``) and the sweep goes on.
On Ray a worker process that dies is retried ``max_retries`` times, then recorded as a failed
record with ``"crashed": True``.

What Ray ships to workers: nothing but the pickled trial inputs. Every node must have quadgait
installed (the same commit: ``pip install -e .`` of this repository, the native module built),
or the cluster must be given a ``runtime_env``; results come back to the driver, which writes
them where the command writes them without Ray.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import socket
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

from tqdm import tqdm

from envs.errors import ConfigError, NativeError

T = TypeVar("T")
Record = dict[str, Any]

RAY_CONNECT_TIMEOUT_S = 5.0
"""How long an existing cluster's address may take to accept a connection before the command
gives up (a bare ``ray.init`` would retry for a minute)."""


def default_workers() -> int:
    """One worker per core."""
    return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class ExecutorSpec:
    """Where trials run (module docstring)."""

    workers: int | None = None
    """Local processes (None: one per core; 1: serially in this process). Ignored on Ray."""
    ray: bool = False
    """An embedded local Ray instance."""
    ray_address: str | None = None
    """An existing Ray cluster's address (``HOST:PORT``, ``auto``)."""
    ray_cpus: int | None = None
    """CPUs of the embedded instance (None: every core)."""
    max_retries: int = 2
    """Retries of a Ray task whose worker died."""
    task_cpus: float = 1.0
    """CPUs each Ray task asks for (a training seed asks for several)."""

    def __post_init__(self) -> None:
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"workers must be ≥ 1, got {self.workers}")
        if self.ray and self.ray_address is not None:
            raise ConfigError("give --ray (embedded) or --ray-address (a cluster), not both")
        if self.ray_cpus is not None and self.ray_cpus < 1:
            raise ConfigError(f"ray_cpus must be ≥ 1, got {self.ray_cpus}")
        if self.max_retries < 0:
            raise ConfigError(f"max_retries must be ≥ 0, got {self.max_retries}")
        if not self.task_cpus > 0:
            raise ConfigError(f"task_cpus must be > 0, got {self.task_cpus}")

    @property
    def uses_ray(self) -> bool:
        return self.ray or self.ray_address is not None


def add_executor_arguments(parser: argparse.ArgumentParser, *, workers: bool = True) -> None:
    """``--workers``, ``--ray``, ``--ray-address`` and ``--ray-cpus`` on ``parser``."""
    if workers:
        parser.add_argument(
            "--workers", type=int, default=None, help="worker processes (default: one per core)"
        )
    parser.add_argument(
        "--ray", action="store_true", help="run the trials on an embedded local Ray instance"
    )
    parser.add_argument(
        "--ray-address", default=None, metavar="ADDR", help="run them on this Ray cluster"
    )
    parser.add_argument(
        "--ray-cpus", type=int, default=None, help="CPUs of the embedded Ray (default: all)"
    )


def spec_from_args(args: argparse.Namespace) -> ExecutorSpec:
    """The :class:`ExecutorSpec` of parsed :func:`add_executor_arguments` options (or the one a
    caller set as ``args.executor``, as the paper report does for each scenario)."""
    given = getattr(args, "executor", None)
    if isinstance(given, ExecutorSpec):
        return given
    return ExecutorSpec(
        workers=getattr(args, "workers", None),
        ray=bool(getattr(args, "ray", False)),
        ray_address=getattr(args, "ray_address", None),
        ray_cpus=getattr(args, "ray_cpus", None),
    )


def failed(error: BaseException, index: int, *, crashed: bool = False) -> Record:
    """The record of trial ``index`` that raised ``error`` (or whose worker died)."""
    return {
        "failed": True,
        "crashed": crashed,
        "error_type": type(error).__name__,
        "error": str(error).strip().splitlines()[0][:500] if str(error).strip() else "",
        "trial_index": index,
    }


def split_failed(records: Sequence[Record]) -> tuple[list[Record], list[Record]]:
    """(the records that succeeded, the failed ones)."""
    ok = [r for r in records if not r.get("failed")]
    bad = [r for r in records if r.get("failed")]
    return ok, bad


def all_succeeded(records: Sequence[Record], what: str) -> list[Record]:
    """``records``, or a NativeError naming how many of ``what``'s trials failed and the first
    error (for fan-outs that need every trial)."""
    ok, bad = split_failed(records)
    if bad:
        first = bad[0]
        raise NativeError(
            f"{what}: {len(bad)} of {len(records)} trials failed; the first: "
            f"{first['error_type']}: {first['error']}"
        )
    return ok


def _guarded(job: tuple[Callable[[Any], Record], Any, int]) -> Record:
    """``trial(param)``, or its failed record: a raising trial never ends the sweep."""
    trial, param, index = job
    try:
        return trial(param)
    except Exception as e:  # the trial's own error, whatever it is: recorded, not raised
        record = failed(e, index)
        record["traceback"] = traceback.format_exc(limit=8)
        return record


def run_trials(
    trial: Callable[[T], Record],
    params: Sequence[T],
    *,
    executor: ExecutorSpec | int | None = None,
    desc: str = "trials",
) -> list[Record]:
    """``trial(p)`` for every ``p``, in order, on ``executor`` (an :class:`ExecutorSpec`, or a
    worker count as before), with a progress bar; failed trials are failed records."""
    spec = executor if isinstance(executor, ExecutorSpec) else ExecutorSpec(workers=executor)
    jobs = [(trial, p, i) for i, p in enumerate(params)]
    if spec.uses_ray:
        with ray_session(spec):
            return _ray_map(jobs, spec, desc)
    workers = default_workers() if spec.workers is None else spec.workers
    bar = {"desc": desc, "unit": "trial", "mininterval": 1.0, "total": len(jobs)}
    if workers <= 1 or len(jobs) <= 1:
        return [_guarded(j) for j in tqdm(jobs, **bar)]
    # Fork: the children inherit the imported modules; no GL context exists yet to be copied.
    with mp.get_context("fork").Pool(workers) as pool:
        return list(tqdm(pool.imap(_guarded, jobs), **bar))


_RAY_DEPTH = 0
"""Nesting of :func:`ray_session` (a command that runs several sweeps starts Ray once)."""


@contextmanager
def ray_session(spec: ExecutorSpec) -> Iterator[Any]:
    """Ray, initialised for ``spec`` and shut down afterwards (the embedded instance) or
    disconnected (a cluster); nested sessions reuse the outer one."""
    global _RAY_DEPTH
    ray = _import_ray()
    if _RAY_DEPTH > 0 or ray.is_initialized():
        _RAY_DEPTH += 1
        try:
            yield ray
        finally:
            _RAY_DEPTH -= 1
        return
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if spec.ray_address is not None:
        check_reachable(spec.ray_address)
        address = spec.ray_address
        cpus = None
    else:
        address = "local"
        cpus = spec.ray_cpus or default_workers()
    try:
        ray.init(
            address=address,
            num_cpus=cpus,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    except Exception as e:  # ConnectionError, RuntimeError, ValueError: all mean "no cluster"
        raise ConfigError(
            f"cannot start or join Ray at {address}: {type(e).__name__}: {e}"
        ) from None
    _RAY_DEPTH += 1
    try:
        yield ray
    finally:
        _RAY_DEPTH -= 1
        ray.shutdown()


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            'Ray is not installed: pip install -e ".[ray]" (or run without --ray)'
        ) from None
    return ray


def check_reachable(address: str) -> None:
    """ConfigError in seconds unless ``address`` (``HOST:PORT``; ``auto`` and ``ray://``
    addresses are left to Ray) accepts a TCP connection."""
    if address == "auto" or address.startswith("ray://"):
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"--ray-address must be HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), RAY_CONNECT_TIMEOUT_S):
            pass
    except OSError as e:
        raise ConfigError(f"cannot reach a Ray cluster at {address}: {e}") from None


def _ray_map(
    jobs: Sequence[tuple[Callable[[Any], Record], Any, int]], spec: ExecutorSpec, desc: str
) -> list[Record]:
    ray = _import_ray()
    # A task's simulations step on the batch's thread pool (rayon): limit it to the task's
    # CPUs, or every task of a 16-core node would start 16 threads.
    threads = str(max(1, int(spec.task_cpus)))
    remote = ray.remote(
        max_retries=spec.max_retries,
        num_cpus=spec.task_cpus,
        runtime_env={"env_vars": {"RAYON_NUM_THREADS": threads}},
    )(_guarded)
    refs = [remote.remote(job) for job in jobs]
    pending = list(refs)
    with tqdm(total=len(refs), desc=desc, unit="trial", mininterval=1.0) as bar:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            bar.update(len(done))
    records: list[Record] = []
    for (_, _, index), ref in zip(jobs, refs, strict=True):
        try:
            records.append(ray.get(ref))
        except ray.exceptions.WorkerCrashedError as e:
            records.append(failed(e, index, crashed=True))
        except ray.exceptions.RayError as e:  # the task could not run (actor, system errors)
            records.append(failed(e, index, crashed=True))
    return records


__all__ = [
    "ExecutorSpec",
    "add_executor_arguments",
    "all_succeeded",
    "default_workers",
    "failed",
    "ray_session",
    "run_trials",
    "spec_from_args",
    "split_failed",
]


def rate(values: Sequence[bool]) -> float:
    """Fraction true (nan for none)."""
    return sum(bool(v) for v in values) / len(values) if len(values) else math.nan
