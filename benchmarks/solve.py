"""Speed and peak memory of the first-exit solves (issue 2).

Run from the repository root::

    python benchmarks/solve.py            # every case, about 4-5 minutes on 2 cores
    python benchmarks/solve.py --only rooms519-full grid1000-auto

Each case runs in a fresh interpreter (``--child CASE``) so that peak memory is that of one case.
Peak memory is read from ``/proc/self/status`` (VmHWM), which also counts SuperLU's C allocations
that ``tracemalloc`` misses. Before each measured call the high-water mark is reset through
``/proc/self/clear_refs`` (Linux >= 4.0); "peak" is then the high-water mark of that call minus
the resident size of an idle interpreter that has imported numpy, scipy and mlmdp_marl, so it
includes the LMDP being solved and whatever the call allocates. Times are the minimum over the
repeats (``time.perf_counter``). The dense reference is ``numpy.linalg.solve`` on the same system
``I - M_I R_II`` and right-hand sides, densified before timing; "ratio" is ours / dense.

Prints a fixed-width table and writes ``benchmarks/solve.json`` (machine, versions, every row).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for path in (str(ROOT), str(HERE)):
    if path not in sys.path:
        sys.path.insert(0, path)

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.linalg  # noqa: E402, F401  (loads scipy's BLAS for threadpoolctl)
import scipy.sparse.linalg  # noqa: E402, F401
from _grids import corridor, rooms_corridor, square_grid  # noqa: E402

from mlmdp_marl import (  # noqa: E402
    factorize,
    full_basis_lmdp,
    solve_desirability,
    solve_full_basis,
)
from mlmdp_marl.solve import ITERATIVE_THRESHOLD  # noqa: E402

MIB = 1024.0 * 1024.0

# --------------------------------------------------------------------------------------------
# Memory and timing helpers (run inside a child)


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status")


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")
        return True
    except OSError:
        return False


class Meter:
    """Collects rows for one case; ``idle_kib`` is the idle interpreter's resident size."""

    def __init__(self, case: str, idle_kib: int, repeats: int) -> None:
        self.case = case
        self.idle_kib = idle_kib
        self.repeats = repeats
        self.rows: list[dict] = []
        self.peak_reset = True

    def run(self, phase: str, fn, *, repeats: int | None = None, **info):
        """Time ``fn()`` (minimum of ``repeats``; the first call is the memory window)."""
        repeats = self.repeats if repeats is None else repeats
        rss_before = _status_kib("VmRSS")
        self.peak_reset &= _reset_peak()
        start, cpu_start = time.perf_counter(), time.process_time()
        result = fn()
        times = [time.perf_counter() - start]
        cpu_times = [time.process_time() - cpu_start]
        hwm = _status_kib("VmHWM")
        for _ in range(repeats - 1):
            start, cpu_start = time.perf_counter(), time.process_time()
            result = fn()
            times.append(time.perf_counter() - start)
            cpu_times.append(time.process_time() - cpu_start)
        row = {
            "case": self.case,
            "phase": phase,
            "best_s": min(times),
            "times_s": times,
            "cpu_s": cpu_times,
            "best_cpu_s": min(cpu_times),
            "peak_mib": (hwm - self.idle_kib) / 1024.0,
            "call_peak_mib": (hwm - rss_before) / 1024.0,
            "rss_before_mib": (rss_before - self.idle_kib) / 1024.0,
        }
        row.update(info)
        self.rows.append(row)
        return result


def _dense_system(lmdp, rhs):
    fact = factorize(lmdp, method="iterative")  # builds the same system without factoring it
    return fact.system.toarray(), np.ascontiguousarray(rhs)


def _single_rhs(lmdp):
    return lmdp.exponentiated_interior_reward * (
        lmdp.interior_boundary @ lmdp.boundary_desirability
    )


def _log10_span(log_z: np.ndarray) -> float:
    finite = log_z[np.isfinite(log_z)]
    return float((finite.max() - finite.min()) / np.log(10.0))


def _accuracy(log_z: np.ndarray, reference: np.ndarray, tol: float = 1e-6) -> dict:
    """Share of states whose log z is within ``tol`` of the reference, and the worst error there."""
    with np.errstate(invalid="ignore"):
        error = np.abs(log_z - reference)
    error = np.where(np.isfinite(error), error, np.inf)
    good = error <= tol
    return {
        "accurate_share": float(good.mean()),
        "max_log_error": float(error.max()),
        "zero_share": float(np.mean(~np.isfinite(log_z))),
    }


# --------------------------------------------------------------------------------------------
# Cases


def _single_case(meter: Meter, lmdp, *, dense: bool, dense_repeats: int | None = None) -> None:
    n = lmdp.n_interior
    fact = meter.run("factorize", lambda: factorize(lmdp, method="lu"), n=n, rhs=1, method="lu")
    meter.run(
        "solve (reuse)",
        lambda: solve_desirability(lmdp, factorization=fact),
        n=n,
        rhs=1,
        method="lu",
    )
    solution = meter.run(
        "end-to-end", lambda: solve_desirability(lmdp), n=n, rhs=1, method="auto", ours=True
    )
    meter.rows[-1]["log10_span"] = _log10_span(solution.log_desirability)
    if dense:
        A, b = _dense_system(lmdp, _single_rhs(lmdp))
        x = meter.run(
            "dense numpy",
            lambda: np.linalg.solve(A, b),
            repeats=dense_repeats,
            n=n,
            rhs=1,
            method="dense",
            dense=True,
        )
        z = solution.desirability[lmdp.interior_states]
        meter.rows[-1]["max_rel_diff"] = float(np.max(np.abs(x - z) / z))


def _full_case(
    meter: Meter, lmdp, *, dense: bool, repeats: int | None = None, end_to_end: bool = True
) -> None:
    """Full basis; ``end_to_end=False`` skips ``solve_full_basis`` (= factorize + solve)."""
    n = lmdp.n_interior
    aug, _ = full_basis_lmdp(lmdp)
    k = aug.n_boundary
    info = {"n": n, "rhs": k}
    if end_to_end:
        meter.run(
            "solve_full_basis",
            lambda: solve_full_basis(lmdp),
            repeats=repeats,
            method="auto",
            ours=True,
            **info,
        )
    meter.run("augment (E11)", lambda: full_basis_lmdp(lmdp), repeats=repeats, method="-", **info)
    fact = meter.run(
        "factorize", lambda: factorize(aug, method="lu"), repeats=repeats, method="lu", **info
    )
    basis = np.eye(k)
    meter.run(
        "solve (reuse)",
        lambda: solve_desirability(aug, basis, factorization=fact),
        repeats=repeats,
        method="lu",
        **info,
    )
    meter.rows[-1]["fact_plus_solve_s"] = meter.rows[-2]["best_s"] + meter.rows[-1]["best_s"]
    if dense:
        rhs = aug.exponentiated_interior_reward[:, None] * (aug.interior_boundary @ basis)
        A, B = _dense_system(aug, rhs)
        meter.run(
            "dense numpy",
            lambda: np.linalg.solve(A, B),
            repeats=repeats,
            method="dense",
            dense=True,
            **info,
        )


def case_corridor200_single(meter: Meter) -> None:
    _single_case(meter, corridor(200), dense=True)


def case_corridor200_full(meter: Meter) -> None:
    _full_case(meter, corridor(200), dense=True)


def case_rooms519_single(meter: Meter) -> None:
    _single_case(meter, rooms_corridor(), dense=True)


def case_rooms519_full(meter: Meter) -> None:
    _full_case(meter, rooms_corridor(), dense=True)


def case_grid100_single(meter: Meter) -> None:
    lmdp = square_grid(100)
    _single_case(meter, lmdp, dense=True, dense_repeats=2)
    reference = solve_desirability(lmdp).log_desirability
    fact = meter.run(
        "factorize",
        lambda: factorize(lmdp, method="iterative"),
        n=lmdp.n_interior,
        rhs=1,
        method="iterative",
    )
    solution = meter.run(
        "solve (log_space=False)",
        lambda: solve_desirability(lmdp, factorization=fact, log_space=False),
        n=lmdp.n_interior,
        rhs=1,
        method="iterative",
    )
    meter.rows[-1].update(_accuracy(solution.log_desirability, reference))


def case_grid100_full(meter: Meter) -> None:
    _full_case(meter, square_grid(100), dense=True, repeats=1, end_to_end=False)


def _grid317(meter: Meter, method: str) -> None:
    lmdp = square_grid(317)
    n = lmdp.n_interior
    fact = meter.run("factorize", lambda: factorize(lmdp, method=method), n=n, rhs=1, method=method)
    solution = meter.run(
        "solve (log_space=False)",
        lambda: solve_desirability(lmdp, factorization=fact, log_space=False),
        n=n,
        rhs=1,
        method=method,
    )
    meter.rows[-1]["fact_plus_solve_s"] = meter.rows[-2]["best_s"] + meter.rows[-1]["best_s"]
    meter.rows[-1]["n_iter"] = solution.n_iter
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        auto = meter.run(
            "end-to-end",
            lambda: solve_desirability(lmdp, method=method),
            n=n,
            rhs=1,
            method=method + " (log_space auto)",
            ours=True,
        )
    meter.rows[-1]["log10_span"] = _log10_span(auto.log_desirability)
    meter.rows[-2].update(_accuracy(solution.log_desirability, auto.log_desirability))


def case_grid317_lu(meter: Meter) -> None:
    _grid317(meter, "lu")


def case_grid317_iterative(meter: Meter) -> None:
    _grid317(meter, "iterative")


def case_grid1000_auto(meter: Meter) -> None:
    lmdp = square_grid(1000)
    n = lmdp.n_interior
    fact = meter.run("factorize", lambda: factorize(lmdp), n=n, rhs=1, method="auto", repeats=2)
    plain = meter.run(
        "solve (log_space=False)",
        lambda: solve_desirability(lmdp, factorization=fact, log_space=False),
        n=n,
        rhs=1,
        method=fact.method,
        repeats=2,
    )
    meter.rows[-1]["n_iter"] = plain.n_iter
    meter.rows[-1]["fact_plus_solve_s"] = meter.rows[-2]["best_s"] + meter.rows[-1]["best_s"]
    one_thread = meter.run(
        "end-to-end (threads=1)",
        lambda: solve_desirability(lmdp, threads=1),
        n=n,
        rhs=1,
        method="auto (sweep)",
        repeats=2,
    )
    meter.rows[-1]["show_cpu"] = True
    solution = meter.run(
        "end-to-end",
        lambda: solve_desirability(lmdp),
        n=n,
        rhs=1,
        method="auto (sweep)",
        ours=True,
        repeats=3,
    )
    meter.rows[-1]["show_cpu"] = True
    meter.rows[-1]["log10_span"] = _log10_span(solution.log_desirability)
    meter.rows[-1]["bit_identical_to_1_thread"] = bool(
        np.array_equal(solution.log_desirability, one_thread.log_desirability)
    )
    meter.rows[-3].update(_accuracy(plain.log_desirability, solution.log_desirability))


def case_grid1000_lu(meter: Meter) -> None:
    lmdp = square_grid(1000)
    n = lmdp.n_interior
    fact = meter.run(
        "factorize", lambda: factorize(lmdp, method="lu"), n=n, rhs=1, method="lu", repeats=1
    )
    meter.rows[-1]["lu_nnz"] = int(fact.lu.L.nnz + fact.lu.U.nnz)
    meter.run(
        "solve (log_space=False)",
        lambda: solve_desirability(lmdp, factorization=fact, log_space=False),
        n=n,
        rhs=1,
        method="lu",
        repeats=1,
    )
    meter.rows[-1]["fact_plus_solve_s"] = meter.rows[-2]["best_s"] + meter.rows[-1]["best_s"]


def case_corridor10k_log(meter: Meter) -> None:
    lmdp = corridor(10_000)
    n = lmdp.n_interior
    fact = meter.run("factorize", lambda: factorize(lmdp, method="lu"), n=n, rhs=1, method="lu")
    plain = meter.run(
        "solve (log_space=False)",
        lambda: solve_desirability(lmdp, factorization=fact, log_space=False),
        n=n,
        rhs=1,
        method="lu",
    )
    meter.rows[-1]["zero_share"] = float(np.mean(plain.desirability == 0.0))
    solution = meter.run(
        "log sweep (log_space=True)",
        lambda: solve_desirability(lmdp, factorization=fact, log_space=True),
        n=n,
        rhs=1,
        method="lu + sweep",
        ours=True,
    )
    log_z = solution.log_desirability
    meter.rows[-1]["log10_span"] = _log10_span(log_z)
    # Where the plain solve is above 1e-280 it is exact (M-matrix LU, no cancellation).
    safe = plain.log_desirability > -280 * np.log(10.0)
    meter.rows[-1]["max_log_error_vs_plain"] = float(
        np.max(np.abs(log_z[safe] - plain.log_desirability[safe]))
    )
    # Independent check of the deep tail: the lazy chain's z ratio between neighbours tends to rho.
    rho = _chain_rho(float(np.exp(-0.1)))
    steps = np.diff(log_z[n // 4 : 3 * n // 4])
    meter.rows[-1]["tail_rate_error"] = float(np.max(np.abs(steps + np.log(rho))))


def _chain_rho(q: float) -> float:
    """Decay per cell of z on the lazy chain far from the exit: rho + 1/rho = 3/q - 1."""
    c = 3.0 / q - 1.0
    return (c - np.sqrt(c * c - 4.0)) / 2.0


CASES = {
    "corridor200-single": case_corridor200_single,
    "corridor200-full": case_corridor200_full,
    "rooms519-single": case_rooms519_single,
    "rooms519-full": case_rooms519_full,
    "grid100-single": case_grid100_single,
    "grid100-full": case_grid100_full,
    "grid317-lu": case_grid317_lu,
    "grid317-iterative": case_grid317_iterative,
    "grid1000-auto": case_grid1000_auto,
    "grid1000-lu": case_grid1000_lu,
    "corridor10k-log": case_corridor10k_log,
}
REPEATS = {
    "corridor200-single": 50,
    "corridor200-full": 30,
    "rooms519-single": 50,
    "rooms519-full": 30,
    "grid100-single": 7,
    "grid317-lu": 3,
    "grid317-iterative": 3,
    "corridor10k-log": 5,
}

# --------------------------------------------------------------------------------------------
# Parent: run children, print the table, write JSON


def _machine() -> dict:
    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "cpu_count": os.cpu_count(),
        "iterative_threshold": ITERATIVE_THRESHOLD,
        "env": {k: v for k, v in os.environ.items() if k.startswith(("OPENBLAS", "OMP", "MKL"))},
    }
    try:
        with open("/proc/cpuinfo") as handle:
            names = [line.split(":", 1)[1].strip() for line in handle if "model name" in line]
        info["cpu"] = names[0] if names else platform.processor()
        with open("/proc/meminfo") as handle:
            info["mem_total_gib"] = int(handle.readline().split()[1]) / MIB
    except OSError:
        pass
    try:
        import threadpoolctl

        info["threadpools"] = threadpoolctl.threadpool_info()
    except ImportError:
        info["threadpools"] = "threadpoolctl not installed"
    return info


def _child(case: str, idle_kib: int, repeats: int | None, blas_threads: int | None) -> None:
    meter = Meter(case, idle_kib, repeats or REPEATS.get(case, 1))
    load = os.getloadavg()[0]
    start = time.perf_counter()
    if blas_threads:
        import threadpoolctl

        with threadpoolctl.threadpool_limits(blas_threads):
            CASES[case](meter)
    else:
        CASES[case](meter)
    for row in meter.rows:
        row["peak_reset"] = meter.peak_reset
        row["case_wall_s"] = time.perf_counter() - start
        row["loadavg_1min"] = [load, os.getloadavg()[0]]
        row["blas_threads"] = blas_threads or "default"
    print(json.dumps(meter.rows))


def _idle_kib() -> int:
    code = (
        "import numpy, scipy.sparse.linalg, scipy.linalg, mlmdp_marl;"
        "print([l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')][0])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    return int(out.stdout.strip())


def _format_table(rows: list[dict]) -> str:
    header = (
        f"{'case':<19} {'n_int':>9} {'rhs':>6} {'phase':<27} {'method':<24} "
        f"{'best ms':>10} {'runs':>4} {'peak MiB':>9} {'ratio':>7}  note"
    )
    lines = [header, "-" * len(header)]
    dense = {r["case"]: r["best_s"] for r in rows if r.get("dense")}
    for r in rows:
        ratio = ""
        if r.get("ours") and r["case"] in dense:
            ratio = f"{r['best_s'] / dense[r['case']]:.4f}"
        if r["phase"] == "solve (reuse)" and "fact_plus_solve_s" in r and r["case"] in dense:
            ratio = f"{r['fact_plus_solve_s'] / dense[r['case']]:.4f}"
        notes = []
        if "fact_plus_solve_s" in r:
            notes.append(f"fact+solve {1e3 * r['fact_plus_solve_s']:.1f} ms")
        if r.get("show_cpu"):
            notes.append(f"cpu {r['best_cpu_s']:.2f} s")
        if "bit_identical_to_1_thread" in r:
            notes.append(f"= 1 thread bit for bit: {r['bit_identical_to_1_thread']}")
        if "n_iter" in r and r["method"] == "iterative":
            notes.append(f"{r['n_iter']} it")
        if "accurate_share" in r:
            notes.append(f"{100 * r['accurate_share']:.1f}% of log z within 1e-6")
        if "log10_span" in r:
            notes.append(f"z spans 1e{r['log10_span']:.0f}")
        if "max_rel_diff" in r:
            notes.append(f"|dense-ours|/z <= {r['max_rel_diff']:.1e}")
        if "lu_nnz" in r:
            notes.append(f"nnz(L+U) {r['lu_nnz'] / 1e6:.1f}M")
        if "max_log_error_vs_plain" in r:
            notes.append(f"vs plain {r['max_log_error_vs_plain']:.1e}")
        if r["phase"] in ("factorize", "solve_full_basis", "dense numpy") and "loadavg_1min" in r:
            if r is next(x for x in rows if x["case"] == r["case"]):
                notes.append(f"load {r['loadavg_1min'][0]:.1f}")
        if "tail_rate_error" in r:
            notes.append(f"tail rate err {r['tail_rate_error']:.1e}")
        lines.append(
            f"{r['case']:<19} {r['n']:>9} {r['rhs']:>6} {r['phase']:<27} {r['method']:<24} "
            f"{1e3 * r['best_s']:>10.3f} {len(r['times_s']):>4} {r['peak_mib']:>9.1f} "
            f"{ratio:>7}  {'; '.join(notes)}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="+", choices=sorted(CASES), help="run these cases only")
    parser.add_argument("--repeats", type=int, help="override the repeats of every case")
    parser.add_argument("--json", type=Path, default=HERE / "solve.json", help="output JSON path")
    parser.add_argument(
        "--blas-threads", type=int, help="limit BLAS threads with threadpoolctl (default: as is)"
    )
    parser.add_argument("--child", choices=sorted(CASES), help=argparse.SUPPRESS)
    parser.add_argument("--idle-kib", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(args.child, args.idle_kib, args.repeats, args.blas_threads)
        return

    cases = args.only or list(CASES)
    load_start = os.getloadavg()
    idle = _idle_kib()
    wall = time.perf_counter()
    rows: list[dict] = []
    for case in cases:
        command = [sys.executable, str(Path(__file__).resolve()), "--child", case]
        command += ["--idle-kib", str(idle)]
        if args.repeats:
            command += ["--repeats", str(args.repeats)]
        if args.blas_threads:
            command += ["--blas-threads", str(args.blas_threads)]
        print(f"... {case}", file=sys.stderr, flush=True)
        out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
        if out.returncode != 0:
            print(out.stderr, file=sys.stderr)
            raise SystemExit(f"case {case} failed (exit {out.returncode})")
        rows.extend(json.loads(out.stdout.strip().splitlines()[-1]))
    machine = _machine()
    machine["idle_interpreter_mib"] = idle / 1024.0
    machine["loadavg_start"] = load_start
    machine["loadavg_end"] = os.getloadavg()
    machine["total_wall_s"] = time.perf_counter() - wall
    machine["command"] = " ".join(["python benchmarks/solve.py", *(argv or sys.argv[1:])])
    table = _format_table(rows)
    print(table)
    print(
        f"\nload average {load_start[0]:.2f} (start) / {machine['loadavg_end'][0]:.2f} (end); "
        f"idle interpreter {idle / 1024:.0f} MiB; wall {machine['total_wall_s']:.0f} s"
    )
    args.json.write_text(json.dumps({"machine": machine, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
