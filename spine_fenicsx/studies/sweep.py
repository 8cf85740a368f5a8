"""Parameter sweeps: one-at-a-time or full factorial, run concurrently in groups of MPI ranks.

``spine-fenicsx sweep <simulation> --param NAME=v1,v2,... [--param ...] [--design oat|factorial]
[--group-size N] [--out DIR] [--quick] [--quantity Q ...] [--set PATH=VALUE ...]``

Parameter names are those the simulation declares (``delta_pi0``, ``k0_np``, ``k0_af``,
``k0_cep``, ``fibre_k1``; ``cce_scale`` and ``sigma0`` on simulations with muscles), or any dotted
config path. The baseline is the simulation's configuration (with ``--set``/``--quick``) and is
always run. Designs:

* ``oat`` (one at a time): the baseline plus, for each parameter and each value, one run with only
  that parameter changed (a value equal to the baseline is the baseline run);
* ``factorial``: the baseline plus every combination of the values.

Under ``mpirun -n N --group-size G`` the N ranks form N/G groups (``comm.Split``) and the runs are
dealt round-robin to the groups, each in its own folder ``out/runs/<name>``. The results are
gathered to rank 0: ``sweep.csv`` and ``sweep.md`` (one row per run), ``tornado.csv`` and
``tornado.png`` (relative change of each quantity vs the baseline at the lowest and highest value of
each parameter; for a factorial design the mean over the runs at that value, i.e. the main
effect). Runs completed earlier with the same configuration are reused (resume).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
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
    folder_name,
    get_path,
    get_simulation,
    parse_assignments,
    parse_value,
    run_cases,
    set_path,
)


def parse_param(text: str) -> tuple[str, list[Any]]:
    """``"k0_np=1e-3,2e-3"`` -> ("k0_np", [0.001, 0.002]).

    Raises:
        ConfigError: no ``=`` or no values.
    """
    if "=" not in text:
        raise ConfigError(f"--param expects NAME=v1,v2,..., got {text!r}")
    name, vals = text.split("=", 1)
    values = [parse_value(v) for v in vals.split(",") if v.strip()]
    if not values:
        raise ConfigError(f"--param {name}: no values given")
    return name.strip(), values


def baseline_values(
    sim: Simulation, params: Mapping[str, Sequence[Any]], base: dict
) -> dict[str, Any]:
    """The baseline value of each parameter (from its first config path)."""
    cfg = sim.resolve(base)
    out = {}
    for name in params:
        paths = sim.parameter_paths(name)
        try:
            out[name] = get_path(cfg, paths[0])
        except ConfigError:
            out[name] = None  # bare runners without a resolvable config
    return out


def _overrides(sim: Simulation, base: dict, values: Mapping[str, Any]) -> dict:
    o = dict(base)
    for name, v in values.items():
        for path in sim.parameter_paths(name):
            o = set_path(o, path, v)
    return o


def build_cases(
    sim: Simulation,
    params: Mapping[str, Sequence[Any]],
    design: str = "oat",
    base: dict | None = None,
) -> list[Case]:
    """The runs of a sweep: the baseline first, then the design's cases.

    Cases whose resolved configuration equals an earlier one are dropped (a value equal to the
    baseline value is the baseline run).

    Raises:
        ConfigError: unknown parameter or design, or a value the simulation rejects.
    """
    base = dict(base or {})
    if design not in ("oat", "factorial"):
        raise ConfigError(f"--design {design!r}: expected 'oat' or 'factorial'")
    for name in params:
        sim.parameter_paths(name)  # validates the name
    combos: list[dict[str, Any]] = [{}]
    if design == "oat":
        for name, vals in params.items():
            combos += [{name: v} for v in vals]
    else:
        names = list(params)
        combos += [dict(zip(names, c, strict=True)) for c in itertools.product(*params.values())]
    cases: list[Case] = []
    seen: set[str] = set()
    for values in combos:
        o = _overrides(sim, base, values)
        key = json.dumps(sim.resolve(o), sort_keys=True, default=str)
        if key in seen:
            continue
        seen.add(key)
        cases.append(Case(folder_name(values), values, o))
    return cases


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else "nan"
    return str(v)


def sweep_table(
    results: Sequence[CaseResult],
    params: Sequence[str],
    base_values: Mapping[str, Any],
    quantities: Sequence[str],
) -> list[dict[str, Any]]:
    """One row per run: parameter values (baseline filled in), quantities, state, wall time."""
    rows = []
    for r in results:
        row: dict[str, Any] = {"run": r.key}
        for p in params:
            row[p] = r.values.get(p, base_values.get(p))
        for q in quantities:
            row[q] = r.quantities.get(q, math.nan)
        row.update(state=r.state, completed=int(r.completed), wall_s=r.wall_s, group=r.group)
        rows.append(row)
    return rows


def tornado_data(
    results: Sequence[CaseResult],
    params: Mapping[str, Sequence[Any]],
    quantities: Sequence[str],
    design: str,
    base_values: Mapping[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Relative change vs the baseline at the lowest and highest value of each parameter.

    OAT: the run with only that parameter at that value. Factorial: the mean of the quantity over
    all runs at that value (the main effect). Rows: quantity, parameter, low, high, baseline value
    of the quantity, rel_low, rel_high (fractions; NaN when a run is missing or failed).
    """
    base = next((r for r in results if not r.values), None)
    rows = []
    for q in quantities:
        f0 = base.quantities.get(q, math.nan) if base and base.completed else math.nan
        for name, vals in params.items():
            numeric = [v for v in vals if isinstance(v, int | float)]
            if not numeric:
                continue
            lo, hi = min(numeric), max(numeric)
            rel = []
            for v in (lo, hi):
                if design == "oat":
                    sel = [r for r in results if r.values == {name: v}]
                else:
                    sel = [r for r in results if r.values and r.values.get(name) == v]
                if not sel and base is not None and (base_values or {}).get(name) == v:
                    sel = [base]  # the value is the baseline's: that run was the baseline
                sel = [r for r in sel if r.completed and q in r.quantities]
                f = sum(r.quantities[q] for r in sel) / len(sel) if sel else math.nan
                rel.append((f - f0) / abs(f0) if f0 != 0.0 and math.isfinite(f0) else math.nan)
            rows.append(
                {
                    "quantity": q,
                    "parameter": name,
                    "low": lo,
                    "high": hi,
                    "baseline": f0,
                    "rel_low": rel[0],
                    "rel_high": rel[1],
                }
            )
    return rows


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write dict rows as CSV (columns of the first row)."""
    if not rows:
        path.write_text("")
        return
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(v) if isinstance(v, float) else v for k, v in r.items()})


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    """A GitHub Markdown table of dict rows."""
    if not rows:
        return ""
    cols = list(columns or rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def plot_tornado(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """One panel per quantity: horizontal bars of the relative change (%) at low/high values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qs = list(dict.fromkeys(r["quantity"] for r in rows))
    if not qs:
        return
    fig, axes = plt.subplots(
        len(qs), 1, figsize=(8, len(qs) * (1.4 + 0.4 * len(rows) / len(qs))), squeeze=False
    )
    for ax, q in zip(axes[:, 0], qs, strict=True):
        sel = [r for r in rows if r["quantity"] == q]

        def width(r: Mapping[str, Any]) -> float:
            vals = [abs(v) for v in (r["rel_low"], r["rel_high"]) if math.isfinite(v)]
            return max(vals) if vals else 0.0

        sel.sort(key=width)
        y = range(len(sel))
        lo = [100 * r["rel_low"] if math.isfinite(r["rel_low"]) else 0.0 for r in sel]
        hi = [100 * r["rel_high"] if math.isfinite(r["rel_high"]) else 0.0 for r in sel]
        # Side by side: low and high can move the quantity the same way.
        ax.barh([k - 0.2 for k in y], lo, height=0.4, color="tab:blue", label="lowest value")
        ax.barh([k + 0.2 for k in y], hi, height=0.4, color="tab:red", label="highest value")
        ax.set_yticks(list(y))
        ax.set_yticklabels([f"{r['parameter']} [{_fmt(r['low'])}, {_fmt(r['high'])}]" for r in sel])
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_title(f"{q} (baseline {_fmt(sel[0]['baseline'])})", fontsize=9)
        ax.set_xlabel("change vs baseline (%)")
    axes[0, 0].legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_sweep(
    sim: Simulation | str,
    params: Mapping[str, Sequence[Any]],
    out: str | Path,
    *,
    design: str = "oat",
    base: dict | None = None,
    quantities: Sequence[str] | None = None,
    group_size: int | None = None,
    comm: Any = None,
    plot: bool = True,
    resume: bool = True,
) -> tuple[list[CaseResult], list[dict[str, Any]]]:
    """Run a sweep and write its tables and tornado plot (rank 0) into ``out``.

    Args:
        sim: the simulation or its registry name.
        params: parameter name -> values.
        out: study folder.
        design: "oat" or "factorial".
        base: overrides of the baseline (merged over the simulation's ``study`` overrides).
        quantities: quantities in the tables (default: the simulation's defaults).
        group_size: ranks per group (default all ranks: one group).
        comm: the communicator (default MPI.COMM_WORLD).
        resume: reuse runs completed earlier with the same configuration.
        plot: write tornado.png.

    Returns:
        (results in case order, table rows), on every rank.
    """
    from mpi4py import MPI

    from spine_fenicsx.output import RunFolder, log0

    comm = MPI.COMM_WORLD if comm is None else comm
    sim = get_simulation(sim) if isinstance(sim, str) else sim
    base = merge(sim.study, base or {})
    cases = build_cases(sim, params, design, base)
    qs = list(quantities or sim.default_quantities)
    _check_quantities(sim, qs)
    out = Path(out)
    folder = RunFolder(out, comm)
    folder.write_provenance(
        command="sweep",
        simulation=sim.name,
        design=design,
        parameters={k: list(v) for k, v in params.items()},
        base_overrides=base,
        group_size=group_size or comm.size,
    )
    log0(
        comm,
        f"sweep {sim.name}: {len(cases)} runs ({design}), "
        f"{comm.size // (group_size or comm.size)} group(s) -> {out}",
    )
    results = run_cases(
        sim, cases, out, comm, group_size, log=lambda m: print(m, flush=True), resume=resume
    )
    if not qs and results:
        qs = sorted(next((r.quantities for r in results if r.quantities), {}))
    bvals = baseline_values(sim, params, base)
    rows = sweep_table(results, list(params), bvals, qs)
    if comm.rank == 0:
        write_csv(out / "sweep.csv", rows)
        torn = tornado_data(results, params, qs, design, bvals)
        write_csv(out / "tornado.csv", torn)
        md = [f"# Sweep of {sim.name} ({design})\n", markdown_table(rows)]
        if torn:
            md += [
                "\n## Relative change vs baseline (%)\n",
                markdown_table(
                    [
                        {**r, "rel_low": 100 * r["rel_low"], "rel_high": 100 * r["rel_high"]}
                        for r in torn
                    ]
                ),
            ]
        (out / "sweep.md").write_text("\n".join(md))
        if plot and torn:
            plot_tornado(torn, out / "tornado.png")
        print(markdown_table(rows), flush=True)
    return results, rows


def _check_quantities(sim: Simulation, qs: Sequence[str]) -> None:
    if sim.quantities:
        bad = [q for q in qs if q not in sim.quantities]
        if bad:
            raise ConfigError(
                f"unknown quantity {', '.join(bad)} of {sim.name}; "
                f"available: {', '.join(sim.quantities)}"
            )


def sweep_parser() -> argparse.ArgumentParser:
    """Argument parser of ``spine-fenicsx sweep``."""
    p = argparse.ArgumentParser(
        prog="spine-fenicsx sweep",
        description="Parameter sweep (one-at-a-time or factorial), runs in concurrent groups of "
        "MPI ranks; tables sweep.csv/.md and a tornado plot. Completed runs are reused.",
    )
    p.add_argument("simulation", help="registered simulation (isolated-disc, ...)")
    p.add_argument(
        "--param",
        action="append",
        required=True,
        metavar="NAME=v1,v2,...",
        help="parameter and its values (repeatable): delta_pi0, k0_np, k0_af, k0_cep, "
        "fibre_k1, cce_scale, sigma0 (where defined), or a dotted config path",
    )
    p.add_argument("--design", choices=("oat", "factorial"), default="oat")
    p.add_argument(
        "--group-size",
        type=int,
        default=None,
        help="MPI ranks per run (default: all ranks, runs one after the other)",
    )
    p.add_argument(
        "--quantity",
        action="append",
        default=None,
        metavar="NAME",
        help="quantity to tabulate (repeatable; default: the simulation's IDP/forces)",
    )
    p.add_argument("--out", default=None, help="study folder (default results/sweep-<simulation>)")
    p.add_argument("--quick", action="store_true", help="the simulation's short protocol")
    p.add_argument("--redo", action="store_true", help="rerun runs that completed earlier")
    p.add_argument(
        "--set",
        action="append",
        default=None,
        metavar="PATH=VALUE",
        help="config override of every run, e.g. protocol.swelling_time=600",
    )
    return p


def sweep_command(argv: list[str]) -> int:
    """``spine-fenicsx sweep ...``; returns 0 if every run completed, 1 if not, 2 on bad input.

    PETSc options (``-spine_snes_monitor``) may follow the command's own arguments.
    """
    from spine_fenicsx.petsc_args import init_petsc, split_petsc

    ours, petsc = split_petsc(list(argv))
    args = sweep_parser().parse_args(ours)
    init_petsc(petsc)
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    try:
        sim = get_simulation(args.simulation)
        params: dict[str, list[Any]] = {}
        for item in args.param:
            name, vals = parse_param(item)
            params[name] = vals
        base = merge(sim.quick if args.quick else {}, parse_assignments(args.set))
        out = args.out or f"results/sweep-{args.simulation}"
        results, _ = run_sweep(
            sim,
            params,
            out,
            design=args.design,
            base=base,
            quantities=args.quantity,
            group_size=args.group_size,
            comm=comm,
            resume=not args.redo,
        )
    except ConfigError as e:
        if comm.rank == 0:
            print(f"spine-fenicsx sweep: {e}", file=sys.stderr)
        return 2
    return 0 if all(r.completed for r in results) else 1


__all__ = [
    "build_cases",
    "parse_param",
    "run_sweep",
    "sweep_command",
    "sweep_parser",
    "tornado_data",
]
