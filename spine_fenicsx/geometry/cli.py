"""``spine-fenicsx mesh``: build the L3-S1 mesh and write mesh, tags, report and renders."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from mpi4py import MPI

from spine_fenicsx.geometry.params import MESH_LEVELS, SIZE_FACTOR_RANGE, size_factor


def _level(text: str) -> str | float:
    if text in MESH_LEVELS:
        return text
    lo, hi = SIZE_FACTOR_RANGE
    try:
        sf = float(text)
        size_factor(sf)  # the one range shared with the config (mesh.size_factor)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"--level must be one of {', '.join(MESH_LEVELS)} or a size factor in "
            f"[{lo:g}, {hi:g}], got {text!r}") from exc
    return sf


def parser() -> argparse.ArgumentParser:
    """Argument parser of ``spine-fenicsx mesh``."""
    ap = argparse.ArgumentParser(prog="spine-fenicsx mesh",
                                 description="Build the parametric L3-S1 mesh (gmsh, mm).")
    ap.add_argument("--level", type=_level, default="default",
                    help=f"mesh level {sorted(MESH_LEVELS, key=lambda k: MESH_LEVELS[k])} or a size factor")
    ap.add_argument("--params", type=Path, default=None,
                    help="geometry TOML (default meshes/l3s1.toml)")
    ap.add_argument("--out", type=Path, default=Path("meshes/generated"), help="output folder")
    ap.add_argument("--stem", default=None, help="file stem (default l3s1_<level>)")
    ap.add_argument("--no-render", action="store_true", help="skip the PNG renders")
    return ap


def write_tables(sm: object, outdir: Path, stem: str) -> list[Path]:
    """Landmark and fascicle tables as CSV (rank 0)."""
    from spine_fenicsx.geometry.api import SpineMesh

    assert isinstance(sm, SpineMesh)
    p1, p2 = outdir / f"{stem}_landmarks.csv", outdir / f"{stem}_fascicles.csv"
    with open(p1, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "side", "level", "feature", "x", "y", "z", "support", "snap_mm"])
        for lm in sm.landmarks:
            w.writerow([lm.name, lm.side, lm.level, lm.feature, *(f"{v:.3f}" for v in lm.xyz),
                        lm.support, f"{lm.snap:.3f}"])
    with open(p2, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "group", "side", "caudal", "cranial", "rest_length_mm", "area_mm2",
                    "source"])
        for f, a, b in sm.fascicles():
            w.writerow([f.name, f.group, f.side, f.caudal, f.cranial,
                        f"{np.linalg.norm(b - a):.2f}", f.area, f.source])
    return [p1, p2]


def mesh_command(argv: list[str] | None = None) -> int:
    """Run ``spine-fenicsx mesh``; returns the exit code (0 on success)."""
    import sys
    import tomllib

    from dolfinx.io import XDMFFile

    from spine_fenicsx.geometry.api import build_spine_mesh
    from spine_fenicsx.geometry.params import load_params
    from spine_fenicsx.geometry.report import write_report

    args = parser().parse_args(argv)
    comm = MPI.COMM_WORLD
    # The geometry file is checked before anything is written (no empty folder is left behind).
    try:
        load_params(args.params)
    except (OSError, tomllib.TOMLDecodeError, ValueError, TypeError, KeyError) as e:
        if comm.rank == 0:
            print(f"spine-fenicsx mesh: --params {args.params}: {e}", file=sys.stderr, flush=True)
        return 2
    lname = args.level if isinstance(args.level, str) else f"sf{args.level:g}"
    stem = args.stem or f"l3s1_{lname}"
    out: Path = args.out
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.Barrier()
    sm = build_spine_mesh(args.level, args.params, comm, msh_path=out / f"{stem}.msh",
                          keep_surfaces=not args.no_render)
    sm.mesh.topology.create_connectivity(2, 3)
    sm.cell_tags.name = "cell_tags"
    sm.facet_tags.name = "facet_tags"
    with XDMFFile(comm, str(out / f"{stem}.xdmf"), "w") as xf:
        xf.write_mesh(sm.mesh)
        xf.write_meshtags(sm.cell_tags, sm.mesh.geometry)
        xf.write_meshtags(sm.facet_tags, sm.mesh.geometry)
    if comm.rank == 0:
        import json

        (out / f"{stem}_tags.json").write_text(json.dumps(sm.tags, indent=1))
        written = [out / f"{stem}.msh", out / f"{stem}.xdmf", out / f"{stem}_tags.json"]
        written += list(write_report(sm.report, out, stem))
        written += write_tables(sm, out, stem)
        if not args.no_render:
            from spine_fenicsx.geometry.render import render_views

            written += render_views(sm, out, stem)
        t = sm.report["total"]
        print(f"mesh level {lname}: {t['cells']} cells, {t['dofs_u_P2']} P2 u dofs, "
              f"minSICN {t['min_sicn']:.3f}, {sm.report['timings_s']['total_s']:.1f} s")
        for w in written:
            print(f"  wrote {w}")
    return 0


if __name__ == "__main__":
    raise SystemExit(mesh_command())
