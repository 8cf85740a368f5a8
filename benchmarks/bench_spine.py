"""Benchmark of the spine simulations: full protocols on one mesh level.

Prints, per simulation: dofs, steps, Newton iterations, wall time, time per Newton iteration and
peak memory (max RSS over ranks). ``standing-after-rest`` restarts from the ``night-rest`` run of
the same invocation, so keep their order.

Usage::

    .venv/bin/python benchmarks/bench_spine.py --level default [--out results/bench] [--quick]
    .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/bench_spine.py --level default
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import spine_fenicsx  # noqa: F401

# isort: split

from mpi4py import MPI  # noqa: E402

from spine_fenicsx.config import merge  # noqa: E402
from spine_fenicsx.geometry import build_spine_mesh  # noqa: E402
from spine_fenicsx.simulations.spine import (  # noqa: E402
    SIMULATIONS,
    SpineSimulation,
    load_config,
    quick_overrides,
)


def main() -> None:
    """Run the benchmark."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--level", default="default", help="mesh level or size factor")
    ap.add_argument("--out", default="results/bench-spine")
    ap.add_argument("--quick", action="store_true", help="shortened protocols")
    ap.add_argument("--only", nargs="*", default=list(SIMULATIONS), choices=SIMULATIONS)
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    try:
        level: str | float = float(args.level)
    except ValueError:
        level = args.level
    t0 = time.perf_counter()
    sm = build_spine_mesh(level, comm=comm)
    t_mesh = time.perf_counter() - t0
    root = Path(args.out)
    rows = []
    for name in args.only:
        ov: dict = {"output": {"xdmf": False, "plots": False, "render": False}}
        if args.quick:
            ov = merge(ov, quick_overrides(name))
        if name == "standing-after-rest":
            ov = merge(ov, {"protocol": {"restart_from": str(root / "night-rest")}})
        if args.level:
            ov = merge(ov, {"mesh": {"size_factor": level} if isinstance(level, float)
                                    else {"level": level}})
        cfg = load_config(name, None, ov)
        w0 = time.perf_counter()
        sim = SpineSimulation(cfg, comm, sm)
        setup = time.perf_counter() - w0
        res = sim.run(root / name)
        wall = time.perf_counter() - w0
        its = res.newton_iterations
        solve = sum(s.wall_time for s in res.steps)
        rss = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, op=MPI.MAX)
        rows.append((name, sim.spine.dofs, len(res.steps), its, setup, wall,
                     solve / max(its, 1), rss / 1024.0, res.completed))
    if comm.rank == 0:
        print(f"\nmesh level {args.level}: meshed in {t_mesh:.1f} s on {comm.size} rank(s)")
        print(f"{'simulation':22s} {'dofs':>8s} {'steps':>5s} {'Newton':>6s} {'setup s':>8s} "
              f"{'wall s':>8s} {'s/iter':>7s} {'peak MB':>8s} done")
        for r in rows:
            print(f"{r[0]:22s} {r[1]:8d} {r[2]:5d} {r[3]:6d} {r[4]:8.1f} {r[5]:8.1f} "
                  f"{r[6]:7.2f} {r[7]:8.0f} {r[8]}")


if __name__ == "__main__":
    main()
