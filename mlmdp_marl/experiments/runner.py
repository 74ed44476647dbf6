"""Sweeps over seeds x conditions through one runner with interchangeable backends.

A sweep is a list of :class:`RunSpec` records and a *job*: a module-level function
``job(spec) -> list[dict]`` that computes the rows of one run. :func:`run_sweep` calls the job once
per spec, on one of three backends, and returns the results in the order of ``specs``:

``"serial"``
    In this process, one after another. Easiest to debug (``pdb`` works).
``"process"`` (the default)
    A :class:`concurrent.futures.ProcessPoolExecutor` with ``jobs`` workers started with the
    ``"forkserver"`` method where the platform has it, else ``"spawn"``.
``"ray"``
    Ray tasks (the optional ``distributed`` extra); this is how a sweep outgrows one machine. If
    Ray is already initialised (say ``ray.init(address=..., runtime_env=...)`` in a script), that
    instance is used and left running; else ``run_sweep`` connects to the cluster at
    ``RAY_ADDRESS`` if set, or starts a local instance with ``jobs`` CPUs, and shuts it down at
    the end. Workers import the job by module name: on a cluster, install mlmdp-marl (and the
    job's module) on every node or ship it with ``runtime_env``; a local instance gets the
    driver's ``sys.path``.

When a job raises, runs not yet started are cancelled, runs in progress finish, and
:class:`SweepError` is raised with the failing spec.

Reproducibility. A job must build every random generator it uses from ``spec.seed`` (for example
``spec.rng()``) and touch no global state, so one spec gives the same rows, bit for bit, on every
backend. The runner helps: each call runs with BLAS/OpenMP limited to one thread (through
``threadpoolctl``, a scikit-learn dependency, and the ``*_NUM_THREADS`` variables), because the
thread count of a BLAS reduction can change its rounding. Seeds come from
:func:`spawn_seeds`, i.e. from ``np.random.SeedSequence(root_seed).spawn(n)``.

Why ``ProcessPoolExecutor`` and not joblib: it is the standard library (no dependency for the
default backend), takes a worker ``initializer`` for thread pinning, an explicit start method, and
yields futures as they complete for the progress bar. joblib's extra features (memmapping large
arrays, the loky executor's reuse) are not needed for jobs that take a spec of a few numbers and
return a few rows.

Why ``"forkserver"`` and not ``"fork"``: forking is fastest but copies a parent that may hold
running threads (OpenMP/BLAS pools, tqdm's monitor thread, Ray's client threads), which can
deadlock the child; Python 3.12 warns about it and 3.14 no longer uses it by default. The fork
server is a clean single-threaded process started once per Python process; it preloads numpy,
scipy and mlmdp_marl, and workers fork from it. Measured on 2 CPUs (a 2-worker sweep of 4 toy
runs): fork 0.1-0.2 s; forkserver 1.8 s for the first sweep of a process, 0.25 s after; spawn
3 s every time. ``start_method`` can override the choice.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import copy
import json
import multiprocessing
import numbers
import os
import pickle
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "BACKENDS",
    "FrozenParams",
    "RunSpec",
    "SweepError",
    "collect_rows",
    "default_jobs",
    "make_specs",
    "run_sweep",
    "spawn_seeds",
]

BACKENDS = ("serial", "process", "ray")
"""The names accepted by ``run_sweep(backend=...)`` and the CLI's ``--backend``."""

THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


class SweepError(RuntimeError):
    """A job raised; ``spec`` is the run that failed and ``__cause__`` the original error."""

    def __init__(self, message: str, spec: RunSpec):
        super().__init__(message)
        self.spec = spec


class FrozenParams(Mapping):
    """An immutable, hashable, picklable mapping of JSON values (the parameters of one run).

    Stored as canonical JSON (sorted keys), so two specs with equal parameters are equal and hash
    alike, and the parameters can go into a manifest unchanged. Reading a list or dict value
    returns a copy, so a job cannot change our first design it was given.
    """

    __slots__ = ("_json", "_values")

    def __init__(self, values: Mapping[str, Any] | None = None):
        values = {} if values is None else values
        if not isinstance(values, Mapping):
            raise TypeError(
                f"params must be a mapping of str to JSON values; got {type(values).__name__}"
            )
        for key in values:
            if not isinstance(key, str):
                raise TypeError(f"params keys must be str; got {key!r} ({type(key).__name__})")
        try:
            text = json.dumps(
                dict(values),
                sort_keys=True,
                separators=(",", ":"),
                allow_nan=False,
                default=_json_scalar,
            )
        except (TypeError, ValueError) as error:
            raise TypeError(
                "params values must be JSON values (str, int, float, bool, None, lists and "
                f"dicts of them; finite floats); {error}"
            ) from None
        object.__setattr__(self, "_json", text)
        object.__setattr__(self, "_values", json.loads(text))

    @classmethod
    def from_json(cls, text: str) -> FrozenParams:
        """Rebuild from the text given by :meth:`to_json`."""
        return cls(json.loads(text))

    def to_json(self) -> str:
        """The canonical JSON text (sorted keys, no spaces)."""
        return self._json

    def to_dict(self) -> dict[str, Any]:
        """A fresh, mutable copy of the parameters."""
        return copy.deepcopy(self._values)

    def __getitem__(self, key: str) -> Any:
        value = self._values[key]
        return copy.deepcopy(value) if isinstance(value, (list, dict)) else value

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __hash__(self) -> int:
        return hash(self._json)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, FrozenParams):
            return self._json == other._json
        if isinstance(other, Mapping):
            return self._values == dict(other)
        return NotImplemented

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FrozenParams is immutable")

    def __reduce__(self):
        return (FrozenParams.from_json, (self._json,))

    def __repr__(self) -> str:
        return f"FrozenParams({self._values!r})"


def _json_scalar(value: Any) -> Any:
    """``json.dumps`` hook: numpy scalars become Python numbers, tuples are lists already."""
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not a JSON value")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: which experiment, which condition, which seed, and its parameters.

    Args:
        experiment: the experiment's registered name (``"forage"``, ``"fig3"``, ...).
        condition: the condition compared in this sweep (``"shared"``, ``"independent"``, ...).
        seed: a non-negative integer; the job builds every generator it uses from it.
        params: the run's parameters, JSON values only; stored as :class:`FrozenParams`.

    Raises:
        TypeError, ValueError: naming the field, what was expected and what came.
    """

    experiment: str
    condition: str
    seed: int
    params: Mapping[str, Any] = field(default_factory=FrozenParams)

    def __post_init__(self) -> None:
        for name in ("experiment", "condition"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise TypeError(f"{name} must be a non-empty str; got {value!r}")
        seed = self.seed
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral):
            raise TypeError(f"seed must be an int; got {seed!r} ({type(seed).__name__})")
        if seed < 0:
            raise ValueError(f"seed must be non-negative; got {seed}")
        object.__setattr__(self, "seed", int(seed))
        if not isinstance(self.params, FrozenParams):
            object.__setattr__(self, "params", FrozenParams(self.params))

    def rng(self) -> np.random.Generator:
        """A new ``np.random.Generator`` seeded with ``seed`` (the same every call)."""
        return np.random.default_rng(self.seed)

    def labels(self) -> dict[str, Any]:
        """The columns that identify this run in a tidy table: experiment, condition, seed."""
        return {"experiment": self.experiment, "condition": self.condition, "seed": self.seed}


def spawn_seeds(root_seed: int, n: int) -> list[int]:
    """``n`` independent integer seeds derived from ``root_seed``.

    Child ``i`` is ``np.random.SeedSequence(root_seed).spawn(n)[i].generate_state(1)[0]``: a
    uint32 from the ``i``-th spawned sequence, returned as a Python int. Child ``i`` does not depend
    on ``n``, so ``spawn_seeds(s, 5) == spawn_seeds(s, 10)[:5]``: adding runs keeps the old ones.
    The seeds are plain ints so that they can be written to CSV and passed to
    ``np.random.default_rng`` or ``env.reset(seed=...)``; two of ``n`` collide with probability
    about ``n**2 / 2**33`` (1e-6 for 100 runs).

    Raises:
        TypeError, ValueError: if ``root_seed`` is not a non-negative int or ``n`` a
            non-negative int.
    """
    for name, value in (("root_seed", root_seed), ("n", n)):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise TypeError(f"{name} must be an int; got {value!r} ({type(value).__name__})")
        if value < 0:
            raise ValueError(f"{name} must be non-negative; got {value}")
    children = np.random.SeedSequence(int(root_seed)).spawn(int(n))
    return [int(child.generate_state(1)[0]) for child in children]


def make_specs(
    experiment: str,
    conditions: Mapping[str, Mapping[str, Any]] | Sequence[str],
    seeds: Iterable[int],
    *,
    params: Mapping[str, Any] | None = None,
) -> list[RunSpec]:
    """The cross product seeds x conditions, seed-major (all conditions of the first seed first).

    Args:
        experiment: the experiment name stored in every spec.
        conditions: condition names, or a mapping from condition name to the parameters that
            differ in that condition (they override ``params``).
        seeds: the seeds, typically ``spawn_seeds(root_seed, n_runs)``.
        params: the parameters common to all runs.
    """
    common = dict(params or {})
    if isinstance(conditions, Mapping):
        overrides = {name: dict(values) for name, values in conditions.items()}
    elif isinstance(conditions, str) or not isinstance(conditions, Sequence):
        raise TypeError(
            "conditions must be a sequence of names or a mapping of name to params; "
            f"got {type(conditions).__name__}"
        )
    else:
        overrides = {name: {} for name in conditions}
    return [
        RunSpec(experiment, name, seed, {**common, **override})
        for seed in seeds
        for name, override in overrides.items()
    ]


def collect_rows(specs: Sequence[RunSpec], results: Sequence[Iterable[Mapping]]) -> list[dict]:
    """Flatten the results of a sweep into tidy rows, each starting with its first design's labels.

    Every row gets ``experiment``, ``condition`` and ``seed`` from its spec (first, so they lead
    the CSV columns). A job may include them itself, but only with our first design's values.

    Raises:
        ValueError: if the lengths differ or a row contradicts its first design's labels.
        TypeError: if a result is not an iterable of mappings.
    """
    if len(specs) != len(results):
        raise ValueError(
            f"specs and results must have one entry each; got {len(specs)} and {len(results)}"
        )
    rows = []
    for spec, result in zip(specs, results, strict=True):
        labels = spec.labels()
        if isinstance(result, Mapping) or not isinstance(result, Iterable):
            raise TypeError(
                f"a job must return a list of dict rows; got {type(result).__name__} for {spec}"
            )
        for row in result:
            if not isinstance(row, Mapping):
                raise TypeError(f"a job's rows must be dicts; got {type(row).__name__} for {spec}")
            for key, value in labels.items():
                if key in row and row[key] != value:
                    raise ValueError(
                        f"row {key}={row[key]!r} contradicts its first design's {key}={value!r}"
                    )
            rows.append({**labels, **row})
    return rows


def default_jobs() -> int:
    """The default number of workers: ``min(2, number of usable CPUs)``."""
    if hasattr(os, "process_cpu_count"):
        count = os.process_cpu_count()
    elif hasattr(os, "sched_getaffinity"):
        count = len(os.sched_getaffinity(0))
    else:
        count = os.cpu_count()
    return max(1, min(2, count or 1))


def run_sweep(
    job: Callable[[RunSpec], Any],
    specs: Sequence[RunSpec],
    *,
    backend: str = "process",
    jobs: int | None = None,
    progress: bool = True,
    desc: str | None = None,
    start_method: str | None = None,
) -> list[Any]:
    """Run ``job(spec)`` for every spec and return the results in the order of ``specs``.

    Args:
        job: a module-level function ``job(spec) -> list[dict]`` (picklable by reference for the
            ``"process"`` and ``"ray"`` backends; no lambdas or closures).
        specs: the runs.
        backend: ``"serial"``, ``"process"`` or ``"ray"`` (see the module docstring).
        jobs: the number of workers (``"process"``; default :func:`default_jobs`) or of CPUs of a
            local Ray instance (default: all). Ignored by ``"serial"``.
        progress: show a progress bar on stderr, updated as runs complete (only when stderr is a
            terminal).
        desc: the progress bar's label; default the experiment of the first spec.
        start_method: multiprocessing start method for ``"process"``; default ``"forkserver"``
            where available, else ``"spawn"``.

    Returns:
        ``[job(spec) for spec in specs]``, computed on the chosen backend.

    Raises:
        ValueError: unknown backend, ``jobs`` not positive, unknown start method.
        TypeError: ``job`` not callable or not picklable, ``specs`` not RunSpecs.
        ImportError: ``backend="ray"`` without Ray installed.
        SweepError: a job raised; the first failure (in completion order) is raised with its spec,
            and the runs not yet started are cancelled.
    """
    if backend not in BACKENDS:
        raise ValueError(
            f"backend must be one of {', '.join(map(repr, BACKENDS))}; got {backend!r}"
        )
    if not callable(job):
        raise TypeError(f"job must be callable; got {type(job).__name__}")
    specs = list(specs)
    for index, spec in enumerate(specs):
        if not isinstance(spec, RunSpec):
            raise TypeError(f"specs[{index}] must be a RunSpec; got {type(spec).__name__}")
    if jobs is not None:
        if isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral) or jobs < 1:
            raise ValueError(f"jobs must be a positive int or None; got {jobs!r}")
        jobs = int(jobs)
    if backend != "serial":
        try:
            pickle.dumps(job)
        except (pickle.PicklingError, AttributeError, TypeError) as error:
            raise TypeError(
                f"job must be a module-level function for backend {backend!r} (it is pickled by "
                f"reference); got {job!r}: {error}"
            ) from None
    if not specs:
        return []
    if desc is None:
        desc = specs[0].experiment
    with _progress_bar(len(specs), desc=desc, enabled=progress) as bar:
        if backend == "serial":
            return _run_serial(job, specs, bar)
        if backend == "process":
            return _run_processes(job, specs, bar, jobs=jobs, start_method=start_method)
        return _run_ray(job, specs, bar, jobs=jobs)


def _run_serial(job, specs, bar) -> list[Any]:
    results = []
    with _single_threaded_blas():
        for spec in specs:
            try:
                results.append(job(spec))
            except Exception as error:
                raise _failure(job, spec, error) from error
            bar.update(1)
    return results


def _run_processes(job, specs, bar, *, jobs, start_method) -> list[Any]:
    if start_method is None:
        methods = multiprocessing.get_all_start_methods()
        start_method = "forkserver" if "forkserver" in methods else "spawn"
    try:
        context = multiprocessing.get_context(start_method)
    except ValueError:
        raise ValueError(
            f"start_method must be one of {multiprocessing.get_all_start_methods()}; "
            f"got {start_method!r}"
        ) from None
    if start_method == "forkserver":
        # The server imports numpy, scipy and mlmdp_marl once; workers fork from it with them
        # loaded, and a server kept from an earlier sweep makes the next one start fast.
        # (Python < 3.13 does not pass sys.path to the server: mlmdp_marl is preloaded only if
        # installed or in the working directory; numpy and scipy always are.)
        preload = ["__main__", "numpy", "scipy.sparse", "mlmdp_marl.experiments.runner"]
        if getattr(job, "__module__", "").startswith("mlmdp_marl."):
            preload.append(job.__module__)
        context.set_forkserver_preload(preload)
    workers = min(jobs or default_jobs(), len(specs))
    results: list[Any] = [None] * len(specs)
    executor = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_initialise_worker
    )
    try:
        futures = {executor.submit(_call_job, job, spec): index for index, spec in enumerate(specs)}
        for future in concurrent.futures.as_completed(futures):
            index = futures[future]
            try:
                results[index] = future.result()
            except Exception as error:
                raise _failure(job, specs[index], error) from error
            bar.update(1)
    finally:
        executor.shutdown(wait=True, cancel_futures=True)
    return results


def _run_ray(job, specs, bar, *, jobs) -> list[Any]:
    try:
        import ray
    except ImportError as error:
        raise ImportError(
            "backend 'ray' needs Ray; install the optional extra: "
            "pip install 'mlmdp-marl[distributed]'"
        ) from error
    started_here = not ray.is_initialized()
    if started_here:
        address = os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address)
        else:
            # Local workers see the driver's sys.path, as process workers do, so a job defined
            # in a script's folder, a test module or an uninstalled checkout can be imported.
            path = os.pathsep.join(os.path.abspath(entry or os.curdir) for entry in sys.path)
            runtime_env = {"env_vars": {"PYTHONPATH": path}}
            ray.init(num_cpus=jobs, include_dashboard=False, runtime_env=runtime_env)
    try:
        remote_call = ray.remote(_call_job)
        job_ref = ray.put(job)
        refs = [remote_call.remote(job_ref, spec) for spec in specs]
        index_of = {ref: index for index, ref in enumerate(refs)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    ray.get(ref)
                except Exception as error:
                    for other in pending:
                        ray.cancel(other)
                    cause = getattr(error, "cause", None) or error
                    raise _failure(job, specs[index_of[ref]], cause) from error
                bar.update(1)
        return ray.get(refs)
    finally:
        if started_here:
            ray.shutdown()


def _call_job(job: Callable[[RunSpec], Any], spec: RunSpec) -> Any:
    """Run one job with BLAS limited to one thread (the same in every backend)."""
    with _single_threaded_blas():
        return job(spec)


def _failure(job, spec: RunSpec, error: BaseException) -> SweepError:
    name = getattr(job, "__qualname__", repr(job))
    return SweepError(f"job {name} failed for {spec}: {type(error).__name__}: {error}", spec)


def _initialise_worker() -> None:
    """Worker initializer: one BLAS/OpenMP thread, for libraries loaded now and later."""
    for name in THREAD_VARIABLES:
        os.environ[name] = "1"
    limits = _threadpool_limits()
    if limits is not None:
        limits(limits=1)


@contextlib.contextmanager
def _single_threaded_blas():
    limits = _threadpool_limits()
    if limits is None:
        yield
        return
    with limits(limits=1):
        yield


def _threadpool_limits():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return None
    return threadpool_limits


class _PlainProgress:
    """A dependency-free progress line on stderr, used when tqdm is not installed."""

    def __init__(self, total: int, desc: str):
        self.total = total
        self.desc = desc
        self.count = 0
        self._write()

    def update(self, n: int) -> None:
        self.count += n
        self._write()

    def close(self) -> None:
        sys.stderr.write("\n")
        sys.stderr.flush()

    def _write(self) -> None:
        sys.stderr.write(f"\r{self.desc}: {self.count}/{self.total} runs")
        sys.stderr.flush()


class _NoProgress:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


@contextlib.contextmanager
def _progress_bar(total: int, *, desc: str, enabled: bool):
    if not enabled or not _stderr_is_terminal():
        bar = _NoProgress()
    else:
        try:
            from tqdm import tqdm
        except ImportError:
            bar = _PlainProgress(total, desc)
        else:
            bar = tqdm(total=total, desc=desc, unit="run", file=sys.stderr, dynamic_ncols=True)
    try:
        yield bar
    finally:
        bar.close()


def _stderr_is_terminal() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False
