"""Mesh refinement study: a simulation on three or more mesh levels, order, extrapolation, GCI.

``spine-fenicsx refine <simulation> --levels coarse default fine [--quantity NAME ...]
[--out DIR] [--quick] [--group-size N] [--set PATH=VALUE ...]``

The levels are geometrically similar meshes of one geometry (the size factors of
``disc_mesh.MESH_LEVELS`` for the isolated disc, ``geometry.MESH_LEVELS`` for the spine: every
element size scales with the factor); the representative cell size of each is h = (V/N)^(1/3)
from its actual cell count N and volume V (Celik et al. 2008), so the refinement ratios are those
of the meshes actually built, not of the nominal size factors. Each consecutive triple of levels is analysed with
:func:`spine_fenicsx.studies.richardson.grid_convergence` (observed order, Richardson
extrapolation, GCI with Fs = 1.25; oscillation and divergence are reported as "not in asymptotic
range"). The finest triple is the headline result.

Time discretisation: the simulation's ``refine`` overrides make the time steps independent of the
mesh (for the isolated disc: dt grows after every converged step regardless of the Newton count),
so the differences between levels are spatial; the number of steps per level is tabulated to show
it.

Writes ``refine_values.csv`` (quantity x level), ``refine.csv`` (one row per quantity and triple:
h, f, ratios, R, status, p, f_ext, GCI...), ``refine.md`` and ``refine.png`` (values vs h with the
extrapolated value at h = 0) into the study folder; runs are in ``out/runs/<level>`` and are reused
when completed with the same configuration.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from spine_fenicsx.config import ConfigError, merge
from spine_fenicsx.studies import (
    Case,
    CaseResult,
    Simulation,
    get_simulation,
    parse_assignments,
    run_cases,
)
from spine_fenicsx.studies.richardson import (
    GridConvergence,
    grid_convergence,
    representative_size,
)
from spine_fenicsx.studies.sweep import write_csv


def level_sizes(results: Sequence[CaseResult], sim: Simulation) -> list[float]:
    """Representative cell size h (mm) of each run, from ``cells`` and ``volume_mm3``.

    Falls back to the level's size factor (relative h) when the run did not report its mesh.
    """
    hs = []
    for r in results:
        q = r.quantities
        if q.get("cells") and q.get("volume_mm3"):
            hs.append(representative_size(q["volume_mm3"], int(q["cells"])))
        else:
            hs.append(float(sim.levels.get(r.key, math.nan)))
    return hs


def analyse(
    levels: Sequence[str], hs: Sequence[float], values: Mapping[str, Sequence[float]]
) -> list[tuple[str, tuple[str, str, str], GridConvergence]]:
    """Grid convergence of every quantity on every consecutive triple of levels (coarse first)."""
    order = sorted(range(len(levels)), key=lambda i: -hs[i])  # coarse -> fine
    out: list[tuple[str, tuple[str, str, str], GridConvergence]] = []
    for q, f in values.items():
        for j in range(len(order) - 2):
            idx = order[j : j + 3]
            trip = (levels[idx[0]], levels[idx[1]], levels[idx[2]])
            fv = [f[i] for i in idx]
            if not all(math.isfinite(v) for v in fv):
                continue
            out.append((q, trip, grid_convergence([hs[i] for i in idx], fv)))
    return out


def _fmt(v: Any, digits: int = 6) -> str:
    if isinstance(v, float):
        return f"{v:.{digits}g}" if math.isfinite(v) else "–"
    return str(v)


def refinement_markdown(
    sim_name: str,
    levels: Sequence[str],
    results: Sequence[CaseResult],
    hs: Sequence[float],
    values: Mapping[str, Sequence[float]],
    analysis: Sequence[tuple[str, tuple[str, str, str], GridConvergence]],
) -> str:
    """The refinement tables: meshes, then one row per quantity (finest triple)."""
    order = sorted(range(len(levels)), key=lambda i: -hs[i])
    lines = [
        f"# Mesh refinement: {sim_name}\n",
        "| level | cells | h (mm) | steps | state |",
        "|---|---|---|---|---|",
    ]
    for i in order:
        r = results[i]
        cells = r.quantities.get("cells", math.nan)
        steps = r.quantities.get("steps", math.nan)
        lines.append(
            f"| {levels[i]} | {_fmt(cells)} | {_fmt(hs[i], 4)} | {_fmt(steps)} | {r.state}"
            f"{'' if r.completed else ' (not completed)'} |"
        )
    head = " | ".join(levels[i] for i in order)
    lines += [
        "",
        f"| quantity | {head} | p | extrapolated | GCI fine (%) | status |",
        "|---|" + "---|" * len(order) + "---|---|---|---|",
    ]
    finest: dict[str, GridConvergence] = {}
    for q, _trip, gc in analysis:
        finest[q] = gc  # the last triple is the finest
    for q, f in values.items():
        g = finest.get(q)
        vals = " | ".join(_fmt(f[i]) for i in order)
        if g is None:
            lines.append(f"| {q} | {vals} | – | – | – | no three finite values |")
            continue
        status = g.status + (f"; {g.note}" if g.note else "")
        if g.status != "monotone convergence":
            status += f" (band ±{_fmt(g.band, 3)})"
        lines.append(
            f"| {q} | {vals} | {_fmt(g.p, 3)} | {_fmt(g.f_ext)} | {_fmt(100 * g.gci21, 3)} | "
            f"{status} |"
        )
    if len(order) > 3:
        lines += ["", "Coarser triples: see refine.csv."]
    return "\n".join(lines) + "\n"


def plot_refinement(
    hs: Sequence[float],
    values: Mapping[str, Sequence[float]],
    analysis: Sequence[tuple[str, tuple[str, str, str], GridConvergence]],
    path: Path,
) -> None:
    """Values vs h per quantity, with the Richardson fit f_ext + (f1 - f_ext)(h/h1)^p."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    qs = list(values)
    if not qs:
        return
    ncol = min(len(qs), 3)
    nrow = math.ceil(len(qs) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.3 * nrow), squeeze=False)
    finest = {q: g for q, _t, g in analysis}
    for k, q in enumerate(qs):
        ax = axes[k // ncol, k % ncol]
        ax.plot(hs, values[q], "o", color="k", label="levels")
        g = finest.get(q)
        if g is not None and g.status == "monotone convergence":
            hh = np.linspace(0.0, max(hs), 100)
            ax.plot(
                hh,
                g.f_ext + (g.f[0] - g.f_ext) * (hh / g.h[0]) ** g.p,
                "-",
                color="tab:blue",
                label=f"p = {g.p:.2f}",
            )
            ax.errorbar(
                [0.0],
                [g.f_ext],
                yerr=[[g.gci21_abs], [g.gci21_abs]],
                fmt="s",
                color="tab:red",
                capsize=3,
                label="extrapolated ± GCI",
            )
        elif g is not None:
            ax.set_title(g.status.split(":")[0], fontsize=8, color="tab:red", loc="right")
        ax.set_xlabel("h = (V/N)^(1/3) (mm)")
        ax.set_ylabel(q)
        ax.set_xlim(left=-0.04 * max(hs))
        ax.legend(fontsize=7)
    for k in range(len(qs), nrow * ncol):
        axes[k // ncol, k % ncol].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_refinement(
    sim: Simulation | str,
    levels: Sequence[str],
    out: str | Path,
    *,
    base: dict | None = None,
    quantities: Sequence[str] | None = None,
    extra_quantities: Sequence[str] = (),
    group_size: int | None = None,
    comm: Any = None,
    plot: bool = True,
    resume: bool = True,
) -> tuple[list[CaseResult], list[float], list[tuple[str, tuple[str, str, str], GridConvergence]]]:
    """Run the levels and write the refinement tables and plot (rank 0) into ``out``.

    Args:
        sim: the simulation or its registry name.
        levels: mesh level names, at least three.
        out: study folder.
        base: overrides of every run (merged over the simulation's ``study`` and ``refine``).
        quantities: quantities to analyse (default: the simulation's defaults).
        extra_quantities: added to those (``--quantity``).
        group_size: ranks per run (default all: levels one after the other).
        comm: communicator (default MPI.COMM_WORLD).
        resume: reuse runs completed earlier with the same configuration.
        plot: write refine.png.

    Returns:
        (results per level in the given order, h per level, analysis), on every rank.

    Raises:
        ConfigError: fewer than three distinct levels, or a level the simulation rejects.
    """
    from mpi4py import MPI

    from spine_fenicsx.output import RunFolder, log0

    comm = MPI.COMM_WORLD if comm is None else comm
    sim = get_simulation(sim) if isinstance(sim, str) else sim
    levels = list(dict.fromkeys(levels))
    if len(levels) < 3:
        raise ConfigError(f"--levels: three or more distinct levels are needed, got {levels}")
    base = merge(merge(sim.study, sim.refine), base or {})
    cases = [Case(lv, {"level": lv}, merge(base, sim.mesh_overrides(lv))) for lv in levels]
    qs = list(dict.fromkeys([*(quantities or sim.default_quantities), *extra_quantities]))
    out = Path(out)
    folder = RunFolder(out, comm)
    folder.write_provenance(
        command="refine",
        simulation=sim.name,
        levels=levels,
        base_overrides=base,
        group_size=group_size or comm.size,
    )
    log0(comm, f"refine {sim.name}: levels {', '.join(levels)} -> {out}")
    results = run_cases(
        sim, cases, out, comm, group_size, log=lambda m: print(m, flush=True), resume=resume
    )
    missing = [q for q in qs if not any(q in r.quantities for r in results)]
    if missing and any(r.quantities for r in results):
        avail = sorted({k for r in results for k in r.quantities})
        raise ConfigError(f"unknown quantity {', '.join(missing)}; available: {', '.join(avail)}")
    hs = level_sizes(results, sim)
    values = {q: [float(r.quantities.get(q, math.nan)) for r in results] for q in qs}
    analysis = analyse(levels, hs, values)
    if comm.rank == 0:
        vrows = []
        for i, r in enumerate(results):
            for q in qs:
                vrows.append(
                    {
                        "quantity": q,
                        "level": levels[i],
                        "size_factor": float(sim.levels.get(levels[i], math.nan)),
                        "cells": r.quantities.get("cells", math.nan),
                        "h_mm": hs[i],
                        "value": values[q][i],
                        "completed": int(r.completed),
                    }
                )
        write_csv(out / "refine_values.csv", vrows)
        write_csv(
            out / "refine.csv",
            [
                {"quantity": q, "levels_coarse_to_fine": " ".join(t), **g.as_row()}
                for q, t, g in analysis
            ],
        )
        md = refinement_markdown(sim.name, levels, results, hs, values, analysis)
        (out / "refine.md").write_text(md)
        if plot:
            plot_refinement(hs, values, analysis, out / "refine.png")
        print(md, flush=True)
    return results, hs, analysis


def refine_parser() -> argparse.ArgumentParser:
    """Argument parser of ``spine-fenicsx refine``."""
    p = argparse.ArgumentParser(
        prog="spine-fenicsx refine",
        description="Mesh refinement study: observed order, Richardson extrapolation and GCI of "
        "each quantity over three or more mesh levels. Completed runs are reused.",
    )
    p.add_argument("simulation", help="registered simulation (isolated-disc, ...)")
    p.add_argument(
        "--levels",
        nargs="+",
        default=["coarse", "default", "fine"],
        help="mesh levels, three or more (default: coarse default fine)",
    )
    p.add_argument(
        "--quantity",
        action="append",
        default=[],
        metavar="NAME",
        help="extra quantity to analyse (repeatable; the IDP/force defaults stay)",
    )
    p.add_argument("--out", default=None, help="study folder (default results/refine-<simulation>)")
    p.add_argument("--quick", action="store_true", help="the simulation's short protocol")
    p.add_argument("--redo", action="store_true", help="rerun runs that completed earlier")
    p.add_argument(
        "--group-size",
        type=int,
        default=None,
        help="MPI ranks per level run (default: all ranks, levels one after the other)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=None,
        metavar="PATH=VALUE",
        help="config override of every run, e.g. protocol.hold_time=600",
    )
    return p


def refine_command(argv: list[str]) -> int:
    """``spine-fenicsx refine ...``; 0 if every level completed, 1 if not, 2 on bad input.

    PETSc options (``-spine_snes_monitor``) may follow the command's own arguments.
    """
    from spine_fenicsx.petsc_args import init_petsc, split_petsc

    ours, petsc = split_petsc(list(argv))
    args = refine_parser().parse_args(ours)
    init_petsc(petsc)
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    try:
        sim = get_simulation(args.simulation)
        base = merge(sim.quick if args.quick else {}, parse_assignments(args.set))
        out = args.out or f"results/refine-{args.simulation}"
        results, _, _ = run_refinement(
            sim,
            args.levels,
            out,
            base=base,
            extra_quantities=args.quantity,
            group_size=args.group_size,
            comm=comm,
            resume=not args.redo,
        )
    except ConfigError as e:
        if comm.rank == 0:
            print(f"spine-fenicsx refine: {e}", file=sys.stderr)
        return 2
    return 0 if all(r.completed for r in results) else 1


__all__ = ["analyse", "refine_command", "refine_parser", "run_refinement"]
