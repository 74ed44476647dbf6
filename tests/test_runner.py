"""Tests of mlmdp_marl.experiments.runner: specs, seeds, and every backend giving the same rows."""

from __future__ import annotations

import os
import pickle
import time

import numpy as np
import pytest

from mlmdp_marl.experiments.cli import TOY_CONDITIONS, toy_job
from mlmdp_marl.experiments.runner import (
    FrozenParams,
    RunSpec,
    SweepError,
    collect_rows,
    default_jobs,
    make_specs,
    run_sweep,
    spawn_seeds,
)

TOY_PARAMS = {"n_agents": 2, "n_steps": 120, "n_checkpoints": 3}


def toy_specs(n_runs: int = 3) -> list[RunSpec]:
    return make_specs("toy", TOY_CONDITIONS, spawn_seeds(7, n_runs), params=TOY_PARAMS)


# Module-level jobs: the process and ray backends pickle them by reference.


def slow_first_job(spec: RunSpec) -> list[dict]:
    """Earlier specs finish later, so completion order is the reverse of spec order."""
    time.sleep(0.3 * (3 - spec.params["index"]))
    return [{"index": spec.params["index"], "pid": os.getpid()}]


def failing_job(spec: RunSpec) -> list[dict]:
    if spec.condition == "broken":
        raise ValueError("this condition always fails")
    return [{"value": 1.0}]


def blas_job(spec: RunSpec) -> list[dict]:
    """A BLAS-heavy run: matrix products whose rounding could depend on the thread count."""
    rng = spec.rng()
    matrix = rng.standard_normal((120, 120))
    product = matrix @ matrix.T @ matrix
    return [{"trace": float(np.trace(product)), "total": float(product.sum())}]


def dispatch_job(spec: RunSpec) -> list[dict]:
    return blas_job(spec) if spec.experiment == "blas" else toy_job(spec)


# --- seeds and specs ---------------------------------------------------------------------------


def test_spawn_seeds_are_the_first_words_of_spawned_sequences():
    children = np.random.SeedSequence(42).spawn(4)
    expected = [int(child.generate_state(1)[0]) for child in children]
    seeds = spawn_seeds(42, 4)
    assert seeds == expected
    assert all(type(seed) is int and 0 <= seed < 2**32 for seed in seeds)
    assert len(set(seeds)) == 4


def test_spawn_seeds_extend_without_changing_earlier_runs():
    assert spawn_seeds(3, 10)[:5] == spawn_seeds(3, 5)
    assert spawn_seeds(3, 5) != spawn_seeds(4, 5)
    assert spawn_seeds(0, 0) == []


@pytest.mark.parametrize(
    ("root_seed", "n", "error"),
    [(-1, 3, ValueError), (1.5, 3, TypeError), (True, 3, TypeError), (0, -2, ValueError)],
    ids=["negative-root", "float-root", "bool-root", "negative-n"],
)
def test_spawn_seeds_rejects_bad_arguments(root_seed, n, error):
    with pytest.raises(error, match="root_seed|n must"):
        spawn_seeds(root_seed, n)


def test_run_spec_is_frozen_hashable_and_picklable():
    spec = RunSpec("forage", "shared", np.int64(5), {"n_agents": np.int64(4), "rooms": [1, 2]})
    assert spec.seed == 5 and type(spec.seed) is int
    assert isinstance(spec.params, FrozenParams)
    assert spec.params == {"n_agents": 4, "rooms": [1, 2]}
    same = RunSpec("forage", "shared", 5, {"rooms": [1, 2], "n_agents": 4})
    assert spec == same and hash(spec) == hash(same)
    assert pickle.loads(pickle.dumps(spec)) == spec
    with pytest.raises(AttributeError):
        spec.seed = 6
    rooms = spec.params["rooms"]
    rooms.append(3)  # a copy: our first design is unchanged
    assert spec.params["rooms"] == [1, 2]


def test_run_spec_rng_is_a_fresh_generator_from_the_seed():
    spec = RunSpec("toy", "baseline", 11)
    assert spec.rng().random() == spec.rng().random() == np.random.default_rng(11).random()
    assert spec.labels() == {"experiment": "toy", "condition": "baseline", "seed": 11}


@pytest.mark.parametrize(
    ("arguments", "error", "message"),
    [
        (("", "c", 0), TypeError, "experiment"),
        (("e", None, 0), TypeError, "condition"),
        (("e", "c", 1.0), TypeError, "seed must be an int"),
        (("e", "c", -3), ValueError, "seed must be non-negative"),
        (("e", "c", 0, {"f": object()}), TypeError, "JSON values"),
        (("e", "c", 0, {"x": float("nan")}), TypeError, "JSON values"),
        (("e", "c", 0, {1: 2}), TypeError, "keys must be str"),
        (("e", "c", 0, [("a", 1)]), TypeError, "mapping"),
    ],
    ids=["empty-experiment", "none-condition", "float-seed", "negative-seed", "object-param",
         "nan-param", "int-key", "list-params"],
)  # fmt: skip
def test_run_spec_validates_fields(arguments, error, message):
    with pytest.raises(error, match=message):
        RunSpec(*arguments)


def test_make_specs_is_seed_major_with_condition_overrides():
    specs = make_specs("e", {"a": {"x": 1}, "b": {"x": 2}}, [10, 20], params={"x": 0, "y": 5})
    assert [(spec.condition, spec.seed) for spec in specs] == [
        ("a", 10), ("b", 10), ("a", 20), ("b", 20)
    ]  # fmt: skip
    assert specs[1].params == {"x": 2, "y": 5}
    assert [spec.condition for spec in make_specs("e", ["p", "q"], [1])] == ["p", "q"]
    with pytest.raises(TypeError, match="conditions"):
        make_specs("e", "ab", [1])


def test_collect_rows_prefixes_labels_and_rejects_contradictions():
    specs = [RunSpec("e", "a", 1), RunSpec("e", "b", 2)]
    rows = collect_rows(specs, [[{"agent": 0, "v": 1.0}], [{"seed": 2, "v": 2.0}]])
    assert rows == [
        {"experiment": "e", "condition": "a", "seed": 1, "agent": 0, "v": 1.0},
        {"experiment": "e", "condition": "b", "seed": 2, "v": 2.0},
    ]
    assert list(rows[0]) == ["experiment", "condition", "seed", "agent", "v"]
    with pytest.raises(ValueError, match="contradicts"):
        collect_rows(specs[:1], [[{"seed": 99}]])
    with pytest.raises(ValueError, match="one entry each"):
        collect_rows(specs, [[]])
    with pytest.raises(TypeError, match="list of dict rows"):
        collect_rows(specs[:1], [{"v": 1}])


# --- run_sweep -----------------------------------------------------------------------------------


def test_default_jobs_is_at_most_two():
    assert 1 <= default_jobs() <= 2


def test_serial_sweep_returns_results_in_spec_order():
    specs = toy_specs(2)
    results = run_sweep(toy_job, specs, backend="serial", progress=False)
    assert results == [toy_job(spec) for spec in specs]
    assert run_sweep(toy_job, [], backend="process") == []


def test_process_sweep_keeps_spec_order_whatever_the_completion_order():
    specs = [RunSpec("order", "c", index, {"index": index}) for index in range(4)]
    results = run_sweep(slow_first_job, specs, backend="process", jobs=2, progress=False)
    assert [result[0]["index"] for result in results] == [0, 1, 2, 3]
    assert all(result[0]["pid"] != os.getpid() for result in results)


def test_process_and_serial_backends_are_bit_identical():
    toy = toy_specs(3)
    blas = [RunSpec("blas", "c", seed) for seed in spawn_seeds(1, 2)]
    serial = run_sweep(toy_job, toy, backend="serial", progress=False)
    parallel = run_sweep(toy_job, toy, backend="process", jobs=2, progress=False)
    assert parallel == serial  # floats compared exactly
    assert run_sweep(blas_job, blas, backend="process", progress=False) == run_sweep(
        blas_job, blas, backend="serial", progress=False
    )


def test_a_progress_bar_does_not_change_results(capsys):
    specs = toy_specs(1)
    assert run_sweep(toy_job, specs, backend="serial", progress=True) == run_sweep(
        toy_job, specs, backend="serial", progress=False
    )


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_a_failing_job_raises_sweep_error_naming_its_spec(backend):
    specs = [RunSpec("e", "fine", 1), RunSpec("e", "broken", 2)]
    with pytest.raises(SweepError, match="broken") as caught:
        run_sweep(failing_job, specs, backend=backend, progress=False)
    assert caught.value.spec == specs[1]
    assert isinstance(caught.value.__cause__, ValueError)


def test_run_sweep_validates_its_arguments():
    specs = toy_specs(1)
    with pytest.raises(ValueError, match="backend must be one of .*'dask'"):
        run_sweep(toy_job, specs, backend="dask")
    with pytest.raises(ValueError, match="jobs must be a positive int"):
        run_sweep(toy_job, specs, backend="process", jobs=0)
    with pytest.raises(TypeError, match="module-level function"):
        run_sweep(lambda spec: [], specs, backend="process")
    with pytest.raises(TypeError, match=r"specs\[0\] must be a RunSpec"):
        run_sweep(toy_job, [("toy", "a", 1)], backend="serial")
    with pytest.raises(TypeError, match="job must be callable"):
        run_sweep("toy_job", specs, backend="serial")
    with pytest.raises(ValueError, match="start_method"):
        run_sweep(toy_job, specs, backend="process", start_method="teleport", progress=False)


def test_serial_backend_accepts_closures():
    specs = toy_specs(1)
    assert run_sweep(lambda spec: [{"seed": spec.seed}], specs, backend="serial") == [
        [{"seed": spec.seed}] for spec in specs
    ]


# --- ray -----------------------------------------------------------------------------------------


def test_ray_backend_starts_and_stops_its_own_local_instance():
    ray = pytest.importorskip("ray")
    if ray.is_initialized() or os.environ.get("RAY_ADDRESS"):
        pytest.skip("needs no running Ray instance and no RAY_ADDRESS")
    specs = toy_specs(2) + [RunSpec("blas", "c", 3)]
    jobs = [toy_job, toy_job, toy_job, toy_job, blas_job]
    assert run_sweep(dispatch_job, specs, backend="ray", jobs=2, progress=False) == [
        job(spec) for job, spec in zip(jobs, specs, strict=True)
    ]  # bit-identical to serial; dispatch_job lives in this test module (the driver's sys.path)
    assert not ray.is_initialized()


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    if os.environ.get("RAY_ADDRESS"):
        pytest.skip("RAY_ADDRESS is set; this test starts its own local instance")
    # Ray workers import jobs by module name: give them this test module and the repository.
    here = os.path.dirname(os.path.abspath(__file__))
    path = os.pathsep.join([here, os.path.dirname(here), os.environ.get("PYTHONPATH", "")])
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": {"PYTHONPATH": path}})
    yield ray
    ray.shutdown()


def test_ray_backend_is_bit_identical_and_ordered(local_ray):
    specs = toy_specs(3)
    assert run_sweep(toy_job, specs, backend="ray", progress=False) == run_sweep(
        toy_job, specs, backend="serial", progress=False
    )
    order = [RunSpec("order", "c", index, {"index": index}) for index in range(4)]
    results = run_sweep(slow_first_job, order, backend="ray", progress=False)
    assert [result[0]["index"] for result in results] == [0, 1, 2, 3]
    assert local_ray.is_initialized()  # an instance it did not start is left running


def test_ray_backend_reports_the_failing_spec(local_ray):
    specs = [RunSpec("e", "fine", 1), RunSpec("e", "broken", 2)]
    with pytest.raises(SweepError, match="broken") as caught:
        run_sweep(failing_job, specs, backend="ray", progress=False)
    assert caught.value.spec == specs[1]
