"""Foragers sharing one library: throughput and the library's memory (issue 6).

1. Throughput. 1, 2, 4 and 8 ``online`` foragers (``OnlineConfig()`` defaults) share one
   library (``library="shared"``) on the 20-room corridor; every run is ``--steps`` env steps
   of ``play_foragers`` (K agent-steps each) timed end to end, growth included. The K values
   are interleaved in rounds and the best round is kept. Target: 8 sharing foragers reach
   >= 70% of 8 times the single forager's rate, i.e. ``rate(8) / (8 rate(1)) >= 0.7`` in
   agent-steps per second. ``--batching`` picks how ``play_foragers`` recomposes the
   foragers of one library (``mlmdp_marl.agents.batched``): ``gemm`` (the default: one
   W Z^T GEMM per step for all due foragers; z changes in its last bits), ``exact`` (batched
   bookkeeping, each forager's own GEMVs: bit-identical to the unbatched run) or ``off``
   (every forager recomposes itself in ``act``, as before the batching).

2. Memory. A generated map of 10 x 10 rooms of 10 x 10 cells (111 x 111 cells, 10,180
   states). The library is fed, through its public ``record``/``commit``, the transitions of
   a breadth-first sweep from the start cell up to N seen states, so the base layer is built
   on exactly N states; then empty commits run until the next model change, which is the
   library's own NMF refresh (the thresholded sparse copy basis of the base layer, solved in
   column blocks, + sparse KL updates). Each N runs in a fresh subprocess, which reports

   * the library's array bytes: every ndarray reachable from the library object (deduplicated
     by buffer; sparse matrices through their data/indices/indptr), and SuperLU factors as
     ``(L.nnz + U.nnz) * 12`` bytes, minus the same sum for the empty library (the env-sized
     static part: passive dynamics, neighbour tables, counts), after the rebuild and after the
     refresh (the view each forager reads is built first, as ``play_foragers`` does);
   * RSS before the refresh, the peak RSS during the refresh commit (VmHWM reset just before
     it through ``/proc/self/clear_refs``), and RSS after it;
   * the sparse NMF target: its entries, entries per column (mean, max) and bytes.

   The refresh is run with ``nmf_iterations=1`` (default 20) to keep the run short: every KL
   iteration allocates the same temporaries, so the peak does not depend on the count; one
   iteration's time is measured separately and the default refresh's time extrapolated.
   Two genesis factors (25, the default, and 100) separate "states x subtasks" from
   "states^2": memory proportional to n k changes 4x between them at a fixed n, memory
   proportional to n^2 does not. The log-log slope of memory against seen states is fitted.

BLAS is pinned to one thread (``OPENBLAS_NUM_THREADS=1`` before numpy is imported, and
``threadpoolctl.threadpool_limits(1)``).

Usage (from the repository root)::

    python benchmarks/sharing.py             # ~4 min, peak ~4.5 GB RSS; writes sharing.json
    python benchmarks/sharing.py --quick     # ~30 s smoke run
    python benchmarks/sharing.py --skip-memory --steps 20000
    python benchmarks/sharing.py --skip-throughput --out benchmarks/sharing_memory.json
    python benchmarks/sharing.py --skip-memory --batching exact
    python benchmarks/sharing.py --skip-memory --rounds 3 --marginal 30000   # + marginal rate
"""

from __future__ import annotations

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_name] = "1"

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections import deque  # noqa: E402
from pathlib import Path  # noqa: E402

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_ROOT))

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from mlmdp_marl.agents import batched  # noqa: E402
from mlmdp_marl.experiments import episodes  # noqa: E402
from mlmdp_marl.experiments.episodes import (  # noqa: E402
    library_for,
    make_env,
    make_foragers,
    play_foragers,
)
from mlmdp_marl.online import OnlineConfig  # noqa: E402

OUT = _HERE / "sharing.json"
N_ROOMS = 20
SEED = 0
AGENT_COUNTS = (1, 2, 4, 8)
TARGET_SHARE = 0.7
GRID_ROOMS, ROOM_SIDE = 10, 10  # 111 x 111 cells, 10,180 states
SIZES = {25: (1250, 2500, 5000, 10_180), 100: (5000, 10_180)}
QUICK_SIZES = {25: (500, 1000, 2000), 100: (2000,)}
BATCHING = ("gemm", "exact", "off")


def set_batching(mode: str) -> None:
    """Make ``play_foragers`` batch shared foragers' recompositions as ``mode`` says."""
    if mode not in BATCHING:
        raise ValueError(f"batching must be one of {BATCHING}; got {mode!r}")
    if mode == "off":
        episodes.shared_groups = lambda *args, **kwargs: []
    else:
        episodes.shared_groups = functools.partial(batched.shared_groups, exact=mode == "exact")


# ----------------------------------------------------------------------------- throughput
def timed_sharing(n_agents: int, steps: int) -> dict:
    env = make_env(n_agents=n_agents, max_cycles=steps, n_rooms=N_ROOMS)
    foragers, libraries = make_foragers("online", env, SEED, config=OnlineConfig())
    wall, cpu = time.perf_counter(), time.process_time()
    result = play_foragers(env, foragers, libraries, seed=SEED, steps=steps, checkpoints=[steps])
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    library = next(iter(libraries.values()))
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "goals": int(sum(g[-1] for g in result.goals_at.values())),
        "coverage_step": result.coverage_step.get(0),
        "library": repr(library),
    }


def bench_sharing(steps: int, rounds: int, marginal: int = 0) -> list[dict]:
    """Rows per K. ``marginal`` > ``steps``: also time runs of ``marginal`` steps, and report
    the marginal rate K (marginal - steps) / (T(marginal) - T(steps)) of the best times: the
    rate once the library's early growth (most rebuilds, the first NMF refreshes) is paid."""
    runs: dict[int, list[dict]] = {k: [] for k in AGENT_COUNTS}
    longer: dict[int, list[dict]] = {k: [] for k in AGENT_COUNTS}
    for index in range(rounds):
        for k in AGENT_COUNTS:
            runs[k].append(timed_sharing(k, steps))
            print(f"  round {index + 1}: {k} forager(s) {runs[k][-1]['wall_s']:7.2f} s")
            if marginal > steps:
                longer[k].append(timed_sharing(k, marginal))
                print(
                    f"  round {index + 1}: {k} forager(s) {longer[k][-1]['wall_s']:7.2f} s "
                    f"({marginal:,} steps)"
                )
    rows = []
    for k in AGENT_COUNTS:
        best = min(runs[k], key=lambda r: r["wall_s"])
        if longer[k]:
            extra = min(r["wall_s"] for r in longer[k]) - best["wall_s"]
            extra_cpu = min(r["cpu_s"] for r in longer[k]) - min(r["cpu_s"] for r in runs[k])
            if extra <= 0 or extra_cpu <= 0:  # the host's noise swallowed the extra steps
                raise SystemExit(
                    f"--marginal: {k} forager(s) took no longer for {marginal:,} steps than for "
                    f"{steps:,} (best {extra:+.3f} s wall, {extra_cpu:+.3f} s CPU); use more "
                    "steps between the two or more --rounds"
                )
            margins = {
                "marginal_steps": marginal,
                "marginal_agent_steps_per_s": k * (marginal - steps) / extra,
                "marginal_agent_steps_per_cpu_s": k * (marginal - steps) / extra_cpu,
                "all_wall_s_marginal": [r["wall_s"] for r in longer[k]],
            }
        else:
            margins = {}
        rows.append(
            {
                "foragers": k,
                "best_wall_s": best["wall_s"],
                "cpu_s_of_best": best["cpu_s"],
                "all_wall_s": [r["wall_s"] for r in runs[k]],
                "best_cpu_s": min(r["cpu_s"] for r in runs[k]),
                "agent_steps_per_s": k * steps / best["wall_s"],
                "agent_steps_per_cpu_s": k * steps / min(r["cpu_s"] for r in runs[k]),
                "env_steps_per_s": steps / best["wall_s"],
                "goals": best["goals"],
                "coverage_step": best["coverage_step"],
                "library": best["library"],
                **margins,
            }
        )
    single = rows[0]["agent_steps_per_s"]
    for row in rows:
        row["share_of_k_times_single"] = row["agent_steps_per_s"] / (row["foragers"] * single)
        row["share_by_cpu"] = row["agent_steps_per_cpu_s"] / (
            row["foragers"] * rows[0]["agent_steps_per_cpu_s"]
        )
        if "marginal_agent_steps_per_s" in row:
            row["marginal_share"] = row["marginal_agent_steps_per_s"] / (
                row["foragers"] * rows[0]["marginal_agent_steps_per_s"]
            )
            row["marginal_share_by_cpu"] = row["marginal_agent_steps_per_cpu_s"] / (
                row["foragers"] * rows[0]["marginal_agent_steps_per_cpu_s"]
            )
    return rows


# ----------------------------------------------------------------------------- memory (child)
def rooms_map(n_side: int, side: int) -> str:
    """A square of ``n_side`` x ``n_side`` rooms of ``side`` x ``side`` cells, one door per wall."""
    width = n_side * (side + 1) + 1
    grid = [["#"] * width for _ in range(width)]
    for i in range(n_side):
        for j in range(n_side):
            top, left = 1 + i * (side + 1), 1 + j * (side + 1)
            for row in range(top, top + side):
                grid[row][left : left + side] = ["."] * side
            if j < n_side - 1:
                grid[top + side // 2][left + side] = "D"
            if i < n_side - 1:
                grid[top + side][left + side // 2] = "D"
    grid[1][1] = "S"
    return "\n".join("".join(row) for row in grid) + "\n"


def array_bytes(root: object) -> tuple[int, int, list[tuple[str, tuple, int]]]:
    """(bytes, SuperLU nnz, largest arrays) of everything reachable from ``root``."""
    seen_objects: set[int] = set()
    seen_buffers: set[int] = set()
    total, lu_nnz = 0, 0
    arrays: list[tuple[str, tuple, int]] = []
    stack = [("library", root)]
    while stack:
        path, obj = stack.pop()
        if id(obj) in seen_objects or obj is None or isinstance(obj, (str, bytes, int, float)):
            continue
        seen_objects.add(id(obj))
        if isinstance(obj, np.ndarray):
            base = obj
            while isinstance(base.base, np.ndarray):
                base = base.base
            if id(base) not in seen_buffers:
                seen_buffers.add(id(base))
                total += base.nbytes
                arrays.append((path, base.shape, base.nbytes))
            continue
        if type(obj).__name__ == "SuperLU":
            nnz = int(obj.L.nnz + obj.U.nnz)
            lu_nnz += nnz
            size = nnz * 12 + obj.perm_r.nbytes + obj.perm_c.nbytes
            total += size
            arrays.append((path + " (SuperLU L+U)", (nnz,), size))
            continue
        if isinstance(obj, dict):
            stack.extend((f"{path}[{k!r}]", v) for k, v in obj.items())
        elif isinstance(obj, (list, tuple, set, frozenset, deque)):
            stack.extend((f"{path}[{i}]", v) for i, v in enumerate(obj))
        elif hasattr(obj, "__dict__") or hasattr(obj, "__slots__"):
            fields = dict(getattr(obj, "__dict__", {}))
            for name in getattr(type(obj), "__slots__", ()):
                if hasattr(obj, name):
                    fields[name] = getattr(obj, name)
            stack.extend((f"{path}.{k}", v) for k, v in fields.items())
    arrays.sort(key=lambda a: -a[2])
    return total, lu_nnz, arrays


def _status(key: str) -> int:
    """A VmRSS / VmHWM line of /proc/self/status, in bytes."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    raise KeyError(key)


class PeakRSS:
    """Peak RSS over a block: VmHWM after resetting it, or a 2 ms sampler if reset fails."""

    def __enter__(self):
        try:
            Path("/proc/self/clear_refs").write_text("5")
            self.method = "VmHWM after clear_refs reset"
        except OSError:
            self.method = "2 ms RSS sampler"
            self._peak, self._stop = _status("VmRSS"), threading.Event()
            self._thread = threading.Thread(target=self._sample, daemon=True)
            self._thread.start()
        return self

    def _sample(self) -> None:
        while not self._stop.is_set():
            self._peak = max(self._peak, _status("VmRSS"))
            time.sleep(0.002)

    def __exit__(self, *_):
        if self.method.startswith("VmHWM"):
            self.peak = _status("VmHWM")
        else:
            self._stop.set()
            self._thread.join()
            self.peak = max(self._peak, _status("VmRSS"))


def memory_child(n_target: int, genesis: int) -> dict:
    from mlmdp_marl.experience import Experience
    from mlmdp_marl.online import copy_basis_target, refine_factors

    env = make_env(n_agents=1, max_cycles=10, layout=rooms_map(GRID_ROOMS, ROOM_SIDE))
    base = env.unwrapped
    n_states = base.layout.n_states
    config = OnlineConfig(genesis_factors=(genesis, 5), nmf_iterations=1)
    library = library_for(env, config)
    static_bytes = array_bytes(library)[0]
    passive = base.passive_dynamics().tocsr()
    start = int(base.layout.start_states[0])
    order, queued, queue = [start], {start}, deque([start])
    while queue:
        state = queue.popleft()
        for target in passive.indices[passive.indptr[state] : passive.indptr[state + 1]]:
            if int(target) not in queued:
                queued.add(int(target))
                order.append(int(target))
                queue.append(int(target))
    order = order[: min(n_target, n_states)]
    agent = library.agents[0]
    rss_start = _status("VmRSS")

    clock = time.perf_counter()
    for previous, state in zip(order[:-1], order[1:], strict=True):
        library.record(agent, Experience(previous, state, 0.0))
    library.commit()
    library.view()
    rebuild_s = time.perf_counter() - clock
    n_seen = library.n_seen
    built_bytes, built_lu_nnz, _ = array_bytes(library)
    rss_built = _status("VmRSS")

    version, waited = library.version, 0
    with PeakRSS() as peak:
        clock = time.perf_counter()
        while library.version == version and waited < 10_000:
            library.commit()
            waited += 1
        refresh_s = time.perf_counter() - clock
    library.view()
    after_bytes, after_lu_nnz, largest = array_bytes(library)
    rss_after = _status("VmRSS")
    view = library.view()
    n_subtasks = library.n_subtasks(0)

    target = copy_basis_target(view.layers[0], config.nmf_threshold)  # cached by the refresh
    per_column = np.bincount(target.indices, minlength=target.shape[1])
    clock = time.perf_counter()  # one KL iteration on the library's target, to extrapolate
    refine_factors(target, view.factors[0], 1)
    iteration_s = time.perf_counter() - clock
    return {
        "n_seen": n_seen,
        "genesis_factor": genesis,
        "n_subtasks": n_subtasks,
        "layers": repr(library),
        "static_bytes": static_bytes,
        "bytes_after_rebuild": built_bytes - static_bytes,
        "lu_nnz_after_rebuild": built_lu_nnz,
        "bytes_after_refresh": after_bytes - static_bytes,
        "lu_nnz_after_refresh": after_lu_nnz,
        "largest_after_refresh": [
            {"path": p, "shape": list(s), "bytes": b} for p, s, b in largest[:6]
        ],
        "rss_start": rss_start,
        "rss_after_rebuild": rss_built,
        "rss_peak_refresh": peak.peak,
        "rss_after_refresh": rss_after,
        "peak_method": peak.method,
        "commits_until_refresh": waited,
        "rebuild_s": rebuild_s,
        "refresh_commit_s": refresh_s,
        "kl_iteration_s": iteration_s,
        "refresh_default_iterations_s_est": refresh_s
        + (config_default_iterations() - 1) * iteration_s,
        "dense_basis_bytes": 8 * n_seen * n_seen,
        "nmf_threshold": config.nmf_threshold,
        "target_nnz": target.nnz,
        "target_nnz_per_column_mean": float(per_column.mean()),
        "target_nnz_per_column_max": int(per_column.max()),
        "target_bytes": target.nbytes(),
    }


def config_default_iterations() -> int:
    return OnlineConfig().nmf_iterations


# ----------------------------------------------------------------------------- memory (parent)
def bench_memory(sizes: dict[int, tuple[int, ...]]) -> list[dict]:
    rows = []
    for genesis, ns in sizes.items():
        for n in ns:
            command = [sys.executable, __file__, "--memory-child", str(n), str(genesis)]
            clock = time.perf_counter()
            done = subprocess.run(command, capture_output=True, text=True, check=False)
            if done.returncode != 0:
                print(done.stderr[-3000:])
                raise RuntimeError(f"memory child n={n} k={genesis} failed")
            row = json.loads(done.stdout.strip().splitlines()[-1])
            row["child_wall_s"] = time.perf_counter() - clock
            rows.append(row)
            print(
                f"  n={row['n_seen']:>6} k={genesis:>3}: subtasks {row['n_subtasks']:>4}, "
                f"library {row['bytes_after_rebuild'] / 2**20:8.1f} -> "
                f"{row['bytes_after_refresh'] / 2**20:8.1f} MiB, peak RSS "
                f"{row['rss_peak_refresh'] / 2**20:8.1f} MiB, refresh {row['refresh_commit_s']:.1f}"
                f" s ({row['child_wall_s']:.0f} s)"
            )
    return rows


def slope(xs, ys) -> float | None:
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = ys > 0
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])


def fit_memory(rows: list[dict]) -> dict:
    default = [r for r in rows if r["genesis_factor"] == 25]
    n = [r["n_seen"] for r in default]
    measures = {
        "library bytes after rebuild": "bytes_after_rebuild",
        "library bytes after refresh": "bytes_after_refresh",
        "LU nnz": "lu_nnz_after_rebuild",
        "NMF target nnz": "target_nnz",
        "peak RSS of refresh - RSS before": None,
        "RSS after refresh - RSS before": None,
    }
    fits = {}
    for label, key in measures.items():
        if key is not None:
            values = [r[key] for r in default]
        elif label.startswith("peak"):
            values = [r["rss_peak_refresh"] - r["rss_after_rebuild"] for r in default]
        else:
            values = [r["rss_after_refresh"] - r["rss_after_rebuild"] for r in default]
        fits[label] = {"slope": slope(n, values), "values": values}
    # bytes ~ a n + b n k + c n^2 over both genesis factors (not collinear across them).
    design, targets = [], {k: [] for k in ("bytes_after_rebuild", "bytes_after_refresh", "peak")}
    for r in rows:
        size, k = r["n_seen"], r["n_subtasks"]
        design.append([size, size * k, size * size])
        targets["bytes_after_rebuild"].append(r["bytes_after_rebuild"])
        targets["bytes_after_refresh"].append(r["bytes_after_refresh"])
        targets["peak"].append(r["rss_peak_refresh"] - r["rss_after_rebuild"])
    design = np.asarray(design, float)
    coefficients = {}
    for key, values in targets.items():
        coef = np.linalg.lstsq(design, np.asarray(values, float), rcond=None)[0]
        coefficients[key] = {
            "bytes_per_state": float(coef[0]),
            "bytes_per_state_x_subtask": float(coef[1]),
            "bytes_per_state_squared": float(coef[2]),
        }
    pairs = []
    by_key = {(r["n_seen"], r["genesis_factor"]): r for r in rows}
    for (size, genesis), r in by_key.items():
        other = by_key.get((size, 25))
        if genesis != 25 and other is not None:
            pairs.append(
                {
                    "n_seen": size,
                    "subtasks": [other["n_subtasks"], r["n_subtasks"]],
                    "bytes_after_rebuild_ratio": other["bytes_after_rebuild"]
                    / r["bytes_after_rebuild"],
                    "bytes_after_refresh_ratio": other["bytes_after_refresh"]
                    / r["bytes_after_refresh"],
                    "peak_increment_ratio": (other["rss_peak_refresh"] - other["rss_after_rebuild"])
                    / (r["rss_peak_refresh"] - r["rss_after_rebuild"]),
                }
            )
    return {"loglog_slopes_k25": fits, "least_squares": coefficients, "k25_vs_k100": pairs}


# ----------------------------------------------------------------------------- main
def load() -> str:
    """The 1, 5 and 15 minute load averages (the machine is shared)."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def mib(value: float) -> str:
    return f"{value / 2**20:,.1f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=10_000, help="env steps per run (10,000)")
    parser.add_argument("--rounds", type=int, default=2, help="timed rounds of every K")
    parser.add_argument(
        "--marginal",
        type=int,
        default=0,
        metavar="STEPS",
        help="also time STEPS-step runs and report the marginal rate between --steps and STEPS",
    )
    parser.add_argument("--quick", action="store_true", help="2,000 steps, 1 round, small N")
    parser.add_argument("--skip-memory", action="store_true")
    parser.add_argument("--skip-throughput", action="store_true")
    parser.add_argument(
        "--memory-child", nargs=2, type=int, metavar=("N", "K"), help=argparse.SUPPRESS
    )
    parser.add_argument(
        "--batching",
        choices=BATCHING,
        default="gemm",
        help="shared foragers' recomposition: one GEMM (default), exact batches, or off",
    )
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    if args.marginal and args.marginal <= (min(args.steps, 2_000) if args.quick else args.steps):
        parser.error(f"--marginal must exceed the run's steps; got {args.marginal:,}")
    set_batching(args.batching)
    if args.memory_child:
        with threadpool_limits(limits=1):
            print(json.dumps(memory_child(*args.memory_child)))
        return 0
    steps, rounds = args.steps, args.rounds
    sizes = SIZES
    if args.quick:
        steps, rounds, sizes = min(steps, 2_000), 1, QUICK_SIZES

    print("BLAS pinned to 1 thread (OPENBLAS_NUM_THREADS=1 + threadpool_limits(1))")
    print(f"load average at start: {load()}")
    rows, share8, share8_cpu, met = [], None, None, None
    if not args.skip_throughput:
        with threadpool_limits(limits=1):
            print(
                f"throughput: {steps:,} env steps per run, {N_ROOMS} rooms, best of {rounds}, "
                f"batching {args.batching}"
            )
            rows = bench_sharing(steps, rounds, args.marginal)
        print()
        print(
            "| foragers | best wall s | best CPU s | agent-steps/s (wall) | agent-steps/s (CPU) "
            "| env steps/s (wall) | rate / (K rate(1)) wall | by CPU | goals |"
        )
        print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for row in rows:
            print(
                f"| {row['foragers']} | {row['best_wall_s']:.2f} | {row['best_cpu_s']:.2f} | "
                f"{row['agent_steps_per_s']:,.0f} | {row['agent_steps_per_cpu_s']:,.0f} | "
                f"{row['env_steps_per_s']:,.0f} | {row['share_of_k_times_single']:.2f} | "
                f"{row['share_by_cpu']:.2f} | {row['goals']} |"
            )
        share8 = rows[-1]["share_of_k_times_single"]
        share8_cpu = rows[-1]["share_by_cpu"]
        met = share8 >= TARGET_SHARE
        print(
            f"rate(8) / (8 rate(1)) = {share8:.2f} wall clock ({share8_cpu:.2f} by CPU time): "
            f"target >= {TARGET_SHARE} {'met' if met else 'missed'}"
        )
        if "marginal_share" in rows[-1]:
            print(
                f"marginal, steps {steps:,} -> {rows[-1]['marginal_steps']:,}: "
                + ", ".join(
                    f"K={row['foragers']} {row['marginal_agent_steps_per_s']:,.0f} agent-steps/s "
                    f"({row['marginal_share']:.2f})"
                    for row in rows
                )
            )

    memory, fits = [], None
    if not args.skip_memory:
        print(
            f"\nmemory: {GRID_ROOMS} x {GRID_ROOMS} rooms of {ROOM_SIDE} x {ROOM_SIDE}, "
            "BFS growth, one subprocess per N (nmf_iterations=1)"
        )
        memory = bench_memory(sizes)
        fits = fit_memory(memory)
        print()
        print(
            "| seen n | k^0 | subtasks | LU nnz | library MiB after rebuild | after refresh | "
            "RSS before MiB | peak RSS in refresh | RSS after | dense n² MiB | target nnz "
            "| nnz/col mean | max | target MiB | refresh s (1 it) | KL it s | "
            "est. refresh s (20 it) |"
        )
        print("|---:" * 17 + "|")
        for r in memory:
            print(
                f"| {r['n_seen']:,} | {r['genesis_factor']} | {r['n_subtasks']} | "
                f"{r['lu_nnz_after_rebuild']:,} | {mib(r['bytes_after_rebuild'])} | "
                f"{mib(r['bytes_after_refresh'])} | {mib(r['rss_after_rebuild'])} | "
                f"{mib(r['rss_peak_refresh'])} | {mib(r['rss_after_refresh'])} | "
                f"{mib(r['dense_basis_bytes'])} | {r['target_nnz']:,} | "
                f"{r['target_nnz_per_column_mean']:.1f} | {r['target_nnz_per_column_max']} | "
                f"{mib(r['target_bytes'])} | {r['refresh_commit_s']:.1f} | "
                f"{r['kl_iteration_s']:.2f} | {r['refresh_default_iterations_s_est']:.0f} |"
            )
        print("\nlog-log slope against seen states (k^0 = 25):")
        for label, fit in fits["loglog_slopes_k25"].items():
            value = "n/a" if fit["slope"] is None else f"{fit['slope']:.2f}"
            print(f"  {label:<36} {value}")
        print("k^0 = 25 against 100 at the same n (n k predicts ~4x, n^2 predicts 1x):")
        for pair in fits["k25_vs_k100"]:
            print(
                f"  n={pair['n_seen']:,} subtasks {pair['subtasks']}: after rebuild "
                f"{pair['bytes_after_rebuild_ratio']:.2f}x, after refresh "
                f"{pair['bytes_after_refresh_ratio']:.2f}x, peak increment "
                f"{pair['peak_increment_ratio']:.2f}x"
            )
        print("least squares bytes = a n + b n k + c n^2:")
        for key, coef in fits["least_squares"].items():
            print(
                f"  {key:<22} a={coef['bytes_per_state']:.0f} "
                f"b={coef['bytes_per_state_x_subtask']:.1f} c={coef['bytes_per_state_squared']:.2f}"
            )
        largest = max((r for r in memory if r["genesis_factor"] == 25), key=lambda r: r["n_seen"])
        print(f"largest arrays at n={largest['n_seen']:,} after the refresh:")
        for item in largest["largest_after_refresh"]:
            print(f"  {mib(item['bytes']):>9} MiB  {item['shape']}  {item['path']}")
    print(f"load average at end: {load()}")

    record = {
        "benchmark": "sharing",
        "steps": steps,
        "rounds": rounds,
        "n_rooms": N_ROOMS,
        "seed": SEED,
        "blas_threads": 1,
        "target_share": TARGET_SHARE,
        "batching": args.batching,
        "share_8": share8,
        "share_8_cpu": share8_cpu,
        "marginal_steps": args.marginal if rows and "marginal_share" in rows[-1] else None,
        "marginal_share_8": rows[-1].get("marginal_share") if rows else None,
        "target_met": met,
        "throughput": rows,
        "memory_map": f"{GRID_ROOMS}x{GRID_ROOMS} rooms of {ROOM_SIDE}x{ROOM_SIDE}",
        "memory": memory,
        "memory_fits": fits,
        "load_average_end": load(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
    }
    args.out.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
