"""Benchmark of the nonlinear solver: the release-1 baseline against the default, side by side.

- baseline: ``solver.method = "newton"``: PETSc SNES Newton with a new Jacobian and a new MUMPS LU
  factorisation every iteration (today's configuration of release 1);
- new: ``solver.method = "reuse"`` (the default): the factorisation is kept while it contracts the
  residual (chord updates), thrown-away updates are redone with a new Jacobian, the lifting
  term is not assembled when the iterate meets the Dirichlet values, and the fitted rotation of
  each vertebra in an update is made finite (``solver.rotation_correction``; docs/model.md §6.3),
  and each step is first solved with the vertebrae held rigid (``solver.predictor = "rigid"``:
  a reduced system, cheap to factorise), the full updates starting from there;
- with ``--nopred``, also ``reuse-nopred``: ``reuse`` without the predictor (the default before
  2026-12-24), for the predictor's own share;
- with ``--predfull``, also ``reuse-predfull``: ``reuse`` whose predictor assembles the full
  Jacobian, bone included (the default until the second stop of 2026-12-24), for the share of its
  bone-free Jacobian (``solver.predictor_jacobian = "full"``);
- with ``--freefac``, also ``reuse-free``: ``reuse`` that frees its full and reduced factorisations
  before making the other (``solver.keep_factorisations = false``, the default before the fourth
  stop of 2026-12-24: the peak memory of one full factorisation, at the price of a symbolic
  analysis of each system per step); the default keeps both from step to step up to
  ``solver.keep_factorisations_max_dofs`` (200,000 dofs: coarse and default), so on fine and
  finer ``reuse`` frees them too;
- with ``--keepfac``, also ``reuse-keep``: ``reuse`` that keeps both at any size (the bound
  raised), for what keeping gives above it;
- with ``--plain``, also ``reuse-plain``: ``reuse`` without the rotation correction and without
  the predictor;
- with ``--bone rigid rigid-cortex``, also the reduced models of ``materials.bone``
  (spine_fenicsx.rigid, docs/model.md §6.4): rigid vertebrae, or a rigid cortical shell and
  posterior elements. They are another model, not another solver, so besides their speed the
  benchmark prints their error against the deformable bone of ``reuse`` (IDP, total pressure,
  heights, fascicle forces, intervertebral rotations, contact forces).

With ``--sim four``, each method runs the four spine simulations of ``scripts/run.sh`` in one
process, in its order (standing, night-rest, standing-after-rest from that method's own night rest,
standing-no-muscles), on one mesh; the summed solve time gives the speed-up, and each simulation
is also printed and compared with the baseline's on its own.

For each mesh level, each method runs the same simulation in its own ``mpirun -n R`` subprocess
(so that its peak memory is its own), one after the other. Printed per level and method: dofs,
steps, Newton iterations (all updates), factorisations, linear solves, solve time, s per Newton
iteration, s per step, wall time, peak memory (max RSS over ranks), and the largest relative
differences of the new method's results from the baseline's at the last time both reached: IDP
(pore pressure) and total pressure per disc, disc heights and the 46 fascicle forces. With
``--ranks 1 2`` the new method is also run on one rank, for the parallel speed-up.

The last line reads ``speedup <level> X.X ...``: the baseline's solve time over the new method's,
same level, same ranks, same invocation.

Usage (a quiet machine: two ranks beside another heavy job run several times slower)::

    .venv/bin/python benchmarks/bench_solver.py --levels coarse default --ranks 2
    .venv/bin/python benchmarks/bench_solver.py --levels finer --max-steps 2
    .venv/bin/python benchmarks/bench_solver.py --levels default --ranks 1 2   # + 2-rank speed-up
    .venv/bin/python benchmarks/bench_solver.py --levels default --bone rigid rigid-cortex
    .venv/bin/python benchmarks/bench_solver.py --levels default --sim four   # the four of run.sh
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("newton", "reuse", "reuse-nopred", "reuse-predfull", "reuse-free", "reuse-keep",
           "reuse-plain", "rigid", "rigid-cortex")
#: The reduced models (``--bone``): ``reuse`` with ``materials.bone`` set to the method's name.
REDUCED = ("rigid", "rigid-cortex")
#: ``--sim four``: the four spine simulations of ``scripts/run.sh``, in its order (the rest
#: before the standing after it, which restarts from the same method's night rest).
FOUR = ("standing", "night-rest", "standing-after-rest", "standing-no-muscles")


def worker(args: argparse.Namespace) -> None:
    """Run one simulation with one method; write the numbers as JSON (``--worker``)."""
    import resource

    from mpi4py import MPI

    import spine_fenicsx  # noqa: F401
    from spine_fenicsx.config import merge
    from spine_fenicsx.simulations.spine import SpineSimulation, load_config, quick_overrides

    comm = MPI.COMM_WORLD
    out = Path(args.out)
    solver = ({"method": "reuse", "rotation_correction": False, "predictor": "none"}
              if args.method == "reuse-plain"
              else {"method": "reuse", "predictor": "none"} if args.method == "reuse-nopred"
              else {"method": "reuse", "predictor_jacobian": "full"}
              if args.method == "reuse-predfull"
              else {"method": "reuse", "keep_factorisations": False}
              if args.method == "reuse-free"
              else {"method": "reuse", "keep_factorisations_max_dofs": 10**9}
              if args.method == "reuse-keep"
              else {"method": "reuse"} if args.method in REDUCED else {"method": args.method})
    ov: dict = {"output": {"xdmf": False, "plots": False, "render": False},
                "solver": solver, "mesh": {"level": args.level}}
    if args.method in REDUCED:
        ov["materials"] = {"bone": args.method}
    if args.max_steps:
        ov = merge(ov, {"time": {"max_steps": args.max_steps}})
    names = FOUR if args.sim == "four" else (args.sim,)
    sm = None  # the mesh: built by the first simulation, shared by the others
    runs: dict[str, dict] = {}
    w_all = time.perf_counter()
    for name in names:
        sov = merge(ov, quick_overrides(name)) if args.quick else ov
        if name == "standing-after-rest":  # from this method's own night rest (as run.sh does)
            sov = merge(sov, {"protocol": {"restart_from": str(out / "night-rest")}})
        w0 = time.perf_counter()
        cfg = load_config(name, None, sov)
        sim = SpineSimulation(cfg, comm, sm)
        sm = sim.spine.sm
        setup = time.perf_counter() - w0
        red = sim.spine.model.problem.reduction  # the rigid bodies' reduction (materials.bone)
        system = red.n_red_global if red is not None else sim.spine.dofs
        res = sim.run(out / (name if len(names) > 1 else "run"))
        runs[name] = {
            "dofs": sim.spine.dofs, "system_dofs": system, "steps": len(res.steps),
            "rejected_steps": res.rejected, "completed": bool(res.completed),
            "newton": res.newton_iterations, "factorizations": res.factorizations,
            "predictor_factorizations": res.predictor_factorizations,
            "solve_s": sum(s.wall_time for s in res.steps), "setup_s": setup,
            "wall_s": time.perf_counter() - w0, "mesh_s": sim.spine.mesh_time,
            "times": [s.t for s in res.steps], "dts": [s.dt for s in res.steps],
        }
    wall = time.perf_counter() - w_all
    rss = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, op=MPI.MAX)
    if comm.rank == 0:
        first = runs[names[0]]
        data = {"method": args.method, "level": args.level, "ranks": comm.size,
                **{k: first[k] for k in ("dofs", "system_dofs", "mesh_s")},
                **{k: sum(r[k] for r in runs.values())
                   for k in ("steps", "rejected_steps", "newton", "factorizations",
                             "predictor_factorizations", "solve_s", "setup_s")},
                "wall_s": wall, "peak_mb": rss / 1024.0,
                "times": first["times"], "dts": first["dts"]}
        if len(names) > 1:
            data["sims"] = runs
        (out / "bench.json").write_text(json.dumps(data, indent=1))


def _history(folder: Path) -> dict[float, dict[str, float]]:
    """history.csv rows by time: IDP, total pressure and height columns."""
    rows: dict[float, dict[str, float]] = {}
    with open(folder / "history.csv") as fh:
        for r in csv.DictReader(fh):
            keep = {k: float(v) for k, v in r.items()
                    if k.startswith(("idp_", "total_pressure_", "height_", "rot_", "contact_",
                                     "muscle_"))
                    and v not in ("", None)}
            rows[round(float(r["t_s"]), 9)] = keep
    return rows


def _forces(folder: Path) -> dict[float, dict[str, float]]:
    """fascicles.csv: force per fascicle by time (none in a run without fascicles)."""
    out: dict[float, dict[str, float]] = {}
    if not (folder / "fascicles.csv").is_file():
        return out
    with open(folder / "fascicles.csv") as fh:
        for r in csv.DictReader(fh):
            out.setdefault(round(float(r["t_s"]), 9), {})[r["name"]] = float(r["force"])
    return out


def _rel_diff(a: dict[str, float], b: dict[str, float], floor: float) -> float:
    """Largest |a - b| / max(|b|, floor) over common keys."""
    return max((abs(a[k] - b[k]) / max(abs(b[k]), floor) for k in b if k in a), default=math.nan)


def compare(new: Path, base: Path) -> dict[str, float]:
    """Differences of the new run's results from the baseline's at the last common time."""
    hn, hb = _history(new), _history(base)
    common = sorted(set(hn) & set(hb))
    t = common[-1]
    fn, fb = _forces(new).get(t, {}), _forces(base).get(t, {})
    fmax = max((abs(v) for v in fb.values()), default=0.0)
    out = {"t_s": t, "same_steps": float(sorted(hn) == sorted(hb))}
    for name, prefix, floor in (("idp", "idp_", 1e-3), ("total_pressure", "total_pressure_", 1e-3),
                                ("height", "height_", 1.0)):
        a = {k: v for k, v in hn[t].items() if k.startswith(prefix)}
        b = {k: v for k, v in hb[t].items() if k.startswith(prefix)}
        out[name] = _rel_diff(a, b, floor)
    # fascicle forces: relative to each force, with a floor of 1e-3 of the largest one
    out["fascicle_force"] = _rel_diff(fn, fb, 1e-3 * fmax)
    # intervertebral rotations (deg) and facet/tip contact forces (N): relative, with floors of
    # 0.1 deg and 1 N (a rotation or force near zero has no meaningful relative error)
    for name, prefix, floor in (("rotation", "rot_", 0.1), ("contact", "contact_", 1.0),
                                ("muscle_vertebra", "muscle_", 1.0)):
        a = {k: v for k, v in hn[t].items() if k.startswith(prefix)}
        b = {k: v for k, v in hb[t].items() if k.startswith(prefix)}
        out[name] = _rel_diff(a, b, floor)
    # the largest change of one fascicle's force (N): a model's error, where a nearly slack
    # fascicle makes the relative one meaningless
    out["fascicle_force_N"] = max((abs(fn[k] - fb[k]) for k in fb if k in fn),
                                  default=math.nan)
    return out


def _diff_line(level: str, what: str, diff: dict[str, float]) -> None:
    """Print the largest relative differences of a run from the baseline's (``compare``)."""
    print(f"  {level}: {what} vs baseline at t = {diff['t_s']:g} s "
          f"({'the same' if diff['same_steps'] else 'different'} time steps): max rel. diff "
          f"IDP {diff['idp']:.1e}, total pressure {diff['total_pressure']:.1e}, "
          f"height {diff['height']:.1e}, fascicle force {diff['fascicle_force']:.1e}")


def _variant_line(level: str, what: str, other: dict, new: dict, base: dict) -> None:
    """Print what a part of the default (``what``) gives: the variant without it against it."""
    d = compare(Path(new["folder"]), Path(other["folder"]))
    print(f"  {level}: {what}: {other['method']} solve / reuse solve = "
          f"{other['solve_s'] / new['solve_s']:.2f} ({other['factorizations']} -> "
          f"{new['factorizations']} full + {new.get('predictor_factorizations', 0)} reduced "
          f"factorisations); baseline / {other['method']} {base['solve_s'] / other['solve_s']:.2f}"
          f"; max rel. diff IDP {d['idp']:.1e}, height {d['height']:.1e}, fascicle force "
          f"{d['fascicle_force']:.1e}; {other['method']} peak memory "
          f"{other['peak_mb'] / base['peak_mb']:.2f} of the baseline's")


def _four_lines(level: str, base: dict, new: dict, label: str) -> dict[str, float]:
    """``--sim four``: each simulation of ``new`` against the baseline's; the worst differences."""
    diffs = []
    for name, folder in base["folders"].items():
        b1, n1 = base["sims"][name], new["sims"][name]
        print(f"  {level}: {name:20s} baseline {b1['solve_s']:7.1f} s solve "
              f"({b1['newton']} Newton, {b1['factorizations']} LU), {label} "
              f"{n1['solve_s']:7.1f} s ({n1['newton']} Newton, {n1['factorizations']}"
              f" LU + {n1['predictor_factorizations']} reduced): "
              f"{b1['solve_s'] / n1['solve_s']:.2f}x, {label}/baseline "
              f"{n1['solve_s'] / b1['solve_s']:.2f}; wall {b1['wall_s']:.1f} / "
              f"{n1['wall_s']:.1f} s")
        diffs.append(compare(Path(new["folders"][name]), Path(folder)))
        _diff_line(level, name, diffs[-1])
    if label != "new":
        print(f"  {level}: {label}, all four: solve {base['solve_s'] / new['solve_s']:.2f}x "
              f"({label}/baseline {new['solve_s'] / base['solve_s']:.2f}), wall "
              f"{base['wall_s'] / new['wall_s']:.2f}x, peak memory "
              f"{new['peak_mb'] / base['peak_mb']:.2f} of the baseline's")
    return {k: (min if k == "same_steps" else max)(
        (d[k] for d in diffs if not math.isnan(d[k])), default=math.nan) for k in diffs[0]}


def launch(args: argparse.Namespace, level: str, method: str, ranks: int, root: Path) -> dict:
    """One worker run under ``mpirun -n ranks``; returns its JSON."""
    out = root / f"{level}-{method}-{ranks}"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    mpirun = Path(sys.executable).with_name("mpirun")
    cmd = [str(mpirun if mpirun.exists() else "mpirun"), "-n", str(ranks), sys.executable,
           str(Path(__file__).resolve()), "--worker", "--method", method, "--level", level,
           "--sim", args.sim, "--out", str(out)]
    if args.max_steps:
        cmd += ["--max-steps", str(args.max_steps)]
    if args.quick:
        cmd.append("--quick")
    print(f"[{time.strftime('%H:%M:%S')}] {level:8s} {method:11s} {ranks} rank(s) ...", flush=True)
    log = out / "worker.log"
    with open(log, "w") as fh:
        rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT).returncode
    if rc != 0:
        raise SystemExit(f"bench_solver: the {method} run on {level} failed (exit {rc}); see {log}")
    data = json.loads((out / "bench.json").read_text())
    data["folder"] = str(out / "run")
    data["folders"] = {name: str(out / name) for name in data.get("sims", {})}
    print(f"           done: {data['solve_s']:.1f} s solve, {data['wall_s']:.1f} s wall", flush=True)
    return data


def machine() -> str:
    """CPU model and core count (lscpu)."""
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    except OSError:
        return "unknown CPU"
    info = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    return f"{info.get('Model name', '?').strip()}, {info.get('CPU(s)', '?').strip()} CPU(s)"


def main() -> None:
    """Run the comparison (or one worker with ``--worker``)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--levels", nargs="+", default=["coarse", "default"])
    ap.add_argument("--ranks", nargs="+", type=int, default=[2],
                    help="rank counts; the baseline runs on the largest, the new method on each")
    ap.add_argument("--sim", default="standing",
                    choices=("standing", "standing-no-muscles", "night-rest", "rom", "four"),
                    help="the simulation; 'four': the four of scripts/run.sh in its order, "
                    "each method on one mesh, the standing after rest from its own night rest")
    ap.add_argument("--max-steps", type=int, default=0, help="stop each run after N steps")
    ap.add_argument("--quick", action="store_true", help="the shortened protocol")
    ap.add_argument("--plain", action="store_true",
                    help="also run reuse without the rotation correction and the predictor "
                    "(reuse-plain)")
    ap.add_argument("--nopred", action="store_true",
                    help="also run reuse without the rigid-vertebra predictor (reuse-nopred: "
                    "the default before 2026-12-24)")
    ap.add_argument("--predfull", action="store_true",
                    help="also run reuse with the predictor's full Jacobian, bone included "
                    "(reuse-predfull: the default before the bone-free one)")
    ap.add_argument("--freefac", action="store_true",
                    help="also run reuse freeing each factorisation before the other is made "
                    "(reuse-free: solver.keep_factorisations = false, the default before the "
                    "fourth stop of 2026-12-24)")
    ap.add_argument("--keepfac", action="store_true",
                    help="also run reuse keeping both factorisations on any mesh (reuse-keep: "
                    "solver.keep_factorisations_max_dofs raised; the default before the sixth "
                    "stop of 2026-12-24)")
    ap.add_argument("--bone", nargs="*", default=[], choices=REDUCED,
                    help="also run these reduced bone models (materials.bone, reuse) and print "
                    "their speed-up and their differences from the deformable bone")
    ap.add_argument("--out", default=None, help="folder for the runs (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the run folders")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--method", choices=METHODS, help=argparse.SUPPRESS)
    ap.add_argument("--level", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    if any(k.startswith(("PMI_", "HYDI_", "OMPI_")) for k in os.environ):
        raise SystemExit("bench_solver: run it without mpirun; it launches its own MPI runs "
                         "(--ranks)")
    if args.sim == "four" and (args.nopred or args.predfull or args.plain or args.keepfac
                               or args.bone):
        raise SystemExit("bench_solver: --sim four compares the baseline with the default (and "
                         "--freefac) only; --nopred, --predfull, --keepfac, --plain and --bone "
                         "take one simulation")
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench-solver-"))
    nmax = max(args.ranks)
    print(f"bench_solver: {args.sim}{' (quick)' if args.quick else ''}"
          f"{f', at most {args.max_steps} steps' if args.max_steps else ''}; {machine()}; "
          f"runs in {root}", flush=True)
    results: dict[str, dict] = {}
    for level in args.levels:
        runs = {("newton", nmax): launch(args, level, "newton", nmax, root)}
        for n in sorted(set(args.ranks), reverse=True):
            runs[("reuse", n)] = launch(args, level, "reuse", n, root)
        if args.nopred:
            runs[("reuse-nopred", nmax)] = launch(args, level, "reuse-nopred", nmax, root)
        if args.predfull:
            runs[("reuse-predfull", nmax)] = launch(args, level, "reuse-predfull", nmax, root)
        if args.freefac:
            runs[("reuse-free", nmax)] = launch(args, level, "reuse-free", nmax, root)
        if args.keepfac:
            runs[("reuse-keep", nmax)] = launch(args, level, "reuse-keep", nmax, root)
        if args.plain:
            runs[("reuse-plain", nmax)] = launch(args, level, "reuse-plain", nmax, root)
        for bone in args.bone:
            runs[(bone, nmax)] = launch(args, level, bone, nmax, root)
        results[level] = {"runs": runs}
    hdr = (f"{'level':8s} {'method':12s} {'ranks':>5s} {'dofs':>8s} {'steps':>5s} {'Newton':>6s} "
           f"{'LU':>4s} {'+pred':>5s} {'solve s':>8s} {'s/Newton':>8s} {'s/step':>7s} {'wall s':>7s} "
           f"{'peak MB':>8s}")
    print("\n" + hdr)
    speed: list[str] = []
    for level, r in results.items():
        for (method, n), d in r["runs"].items():
            print(f"{level:8s} {method:12s} {n:5d} {d['dofs']:8d} {d['steps']:5d} {d['newton']:6d} "
                  f"{d['factorizations']:4d} {d.get('predictor_factorizations', 0):5d} "
                  f"{d['solve_s']:8.1f} "
                  f"{d['solve_s'] / max(d['newton'], 1):8.2f} "
                  f"{d['solve_s'] / max(d['steps'], 1):7.1f} {d['wall_s']:7.1f} "
                  f"{d['peak_mb']:8.0f}")
        base, new = r["runs"][("newton", nmax)], r["runs"][("reuse", nmax)]
        if base["folders"]:  # --sim four: each simulation on its own, then the worst
            r["diff"] = _four_lines(level, base, new, "new")
            if ("reuse-free", nmax) in r["runs"]:
                r["diff-free"] = _four_lines(level, base, r["runs"][("reuse-free", nmax)],
                                             "reuse-free")
        else:
            r["diff"] = compare(Path(new["folder"]), Path(base["folder"]))
            _diff_line(level, "new", r["diff"])
        s = base["solve_s"] / new["solve_s"]
        print(f"  {level}: solve {s:.2f}x, wall {base['wall_s'] / new['wall_s']:.2f}x, "
              f"per step {(base['solve_s'] / base['steps']) / (new['solve_s'] / new['steps']):.2f}x"
              f", peak memory {new['peak_mb'] / base['peak_mb']:.2f} of the baseline's")
        for variant, what in (("reuse-nopred", "rigid predictor"),
                              ("reuse-predfull", "predictor's bone-free Jacobian"),
                              ("reuse-free", "factorisations kept from step to step"),
                              ("reuse-keep", "factorisations freed above the dof bound"),
                              ("reuse-plain", "rotation correction and predictor")):
            if (variant, nmax) in r["runs"] and not base["folders"]:  # four: above
                _variant_line(level, what, r["runs"][(variant, nmax)], new, base)
        for bone in args.bone:
            red = r["runs"][(bone, nmax)]
            d3 = compare(Path(red["folder"]), Path(new["folder"]))
            r[f"diff-{bone}"] = d3
            print(f"  {level}: bone {bone}: solve {base['solve_s'] / red['solve_s']:.2f}x the "
                  f"baseline's speed, {new['solve_s'] / red['solve_s']:.2f}x reuse's; "
                  f"{red['solve_s'] / max(red['newton'], 1):.2f} s per Newton iteration; "
                  f"{red['system_dofs']} dofs in the factorised system (of {red['dofs']}); "
                  "peak memory "
                  f"{red['peak_mb'] / base['peak_mb']:.2f} of the baseline's. Model error against "
                  f"deformable bone (reuse) at t = {d3['t_s']:g} s: max rel. diff IDP "
                  f"{d3['idp']:.1e}, total pressure {d3['total_pressure']:.1e}, height "
                  f"{d3['height']:.1e}, summed fascicle force per vertebra and side "
                  f"{d3['muscle_vertebra']:.1e}, one fascicle's force {d3['fascicle_force_N']:.2f}"
                  f" N, rotation {d3['rotation']:.1e}, contact force {d3['contact']:.1e}")
        if ("reuse", 1) in r["runs"] and nmax > 1:
            one = r["runs"][("reuse", 1)]
            print(f"  {level}: {nmax}-rank speed-up over 1 rank (reuse, solve time): "
                  f"{one['solve_s'] / new['solve_s']:.2f}")
        speed.append(f"{level} {s:.1f}")
    (root / "bench_solver.json").write_text(json.dumps(
        {lv: {"runs": {f"{m}-{n}": d for (m, n), d in r["runs"].items()},
              **{k: v for k, v in r.items() if k.startswith("diff")}}
         for lv, r in results.items()}, indent=1))
    if not args.keep and not args.out:
        shutil.rmtree(root, ignore_errors=True)
    print("speedup " + " ".join(speed))


if __name__ == "__main__":
    main()
