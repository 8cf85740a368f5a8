"""Run folders: provenance, CSV time histories and XDMF field series (flushed every step).

Every run folder holds ``config.toml`` (the validated configuration actually used),
``provenance.json`` (code version and dirty flag, library versions, MPI ranks, PETSc options, mesh
hash), ``status.json`` (running / completed / stopped and why) and the results. Only rank 0 writes
text files; XDMF is written collectively.
"""

from __future__ import annotations

import csv
import datetime
import hashlib
import json
import platform
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spine_fenicsx import _compat  # noqa: F401

# isort: split

import dolfinx  # noqa: E402
import dolfinx.io  # noqa: E402
from mpi4py import MPI  # noqa: E402

from spine_fenicsx import __version__  # noqa: E402
from spine_fenicsx.config import dumps_toml, to_dict  # noqa: E402


def log0(comm: MPI.Comm, msg: str) -> None:
    """Print on rank 0 only (flushed, for progress lines under mpirun)."""
    if comm.rank == 0:
        print(msg, flush=True)


def git_state() -> dict[str, Any]:
    """Commit hash and dirty flag of the source tree of this package, if it is a git checkout."""
    root = Path(__file__).resolve().parent.parent
    try:
        h = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        d = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if h.returncode == 0:
            return {"commit": h.stdout.strip(), "dirty": bool(d.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        pass
    return {"commit": None, "dirty": None}


def library_versions() -> dict[str, str]:
    """Versions of the numerical stack."""
    import basix
    import ffcx
    import gmsh
    import mpi4py
    import petsc4py
    import ufl
    from petsc4py import PETSc

    return {
        "spine_fenicsx": __version__,
        "dolfinx": dolfinx.__version__,
        "basix": basix.__version__,
        "ufl": ufl.__version__,
        "ffcx": ffcx.__version__,
        "petsc": ".".join(str(v) for v in PETSc.Sys.getVersion()),
        "petsc4py": petsc4py.__version__,
        "mpi4py": mpi4py.__version__,
        "mpi_library": MPI.Get_library_version().splitlines()[0].strip(),
        "gmsh": gmsh.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def mesh_hash(mesh: dolfinx.mesh.Mesh) -> str:
    """A rank-count independent hash of the mesh: sorted rounded vertex coordinates + cell count."""
    tdim = mesh.topology.dim
    n_cells = mesh.topology.index_map(tdim).size_global
    nv = mesh.geometry.index_map().size_local
    x = np.round(mesh.geometry.x[:nv], 9)
    allx = mesh.comm.gather(x, root=0)
    digest = ""
    if mesh.comm.rank == 0:
        X = np.concatenate(allx)
        X = X[np.lexsort(X.T[::-1])]
        hsh = hashlib.sha256(X.tobytes())
        hsh.update(str(n_cells).encode())
        digest = hsh.hexdigest()[:16]
    return mesh.comm.bcast(digest, root=0)


class RunFolder:
    """A results folder with provenance and status, safe under MPI."""

    def __init__(self, path: str | Path, comm: MPI.Comm) -> None:
        self.path = Path(path)
        self.comm = comm
        if comm.rank == 0:
            self.path.mkdir(parents=True, exist_ok=True)
        comm.Barrier()

    def write_config(self, cfg: Any) -> None:
        """The configuration actually used, as TOML."""
        if self.comm.rank == 0:
            (self.path / "config.toml").write_text(dumps_toml(to_dict(cfg)))

    def write_provenance(self, filename: str = "provenance.json", **extra: Any) -> None:
        """Versions, code state, ranks and anything passed (mesh hash, PETSc options...)."""
        info = {
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "code": git_state(),
            "versions": library_versions(),
            "mpi_ranks": self.comm.size,
            "host": platform.node(),
        }
        info.update(extra)
        self.write_json(filename, info)

    def write_json(self, name: str, data: Any) -> None:
        """Write a JSON file (rank 0)."""
        if self.comm.rank == 0:
            (self.path / name).write_text(json.dumps(data, indent=2, default=_jsonable))

    def status(self, state: str, **info: Any) -> None:
        """Record the run state: running, completed or stopped (with the reason)."""
        self.write_json("status.json", {"state": state, **info})


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def _value(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


def read_csv_rows(path: str | Path) -> tuple[list[str], list[dict[str, Any]]]:
    """Column names and rows of a history CSV written here; numbers as floats, text as str."""
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        rows = [{k: _value(v) for k, v in r.items()} for r in reader]
        return list(reader.fieldnames or []), rows


def _read_rows(path: Path, columns: list[str], last_step: int) -> tuple[list[dict[str, Any]], str]:
    """Rows of an existing history with step <= last_step, or an error message."""
    if not path.is_file():
        return [], f"cannot resume: {path} does not exist"
    names, rows = read_csv_rows(path)
    if names != columns:
        return [], (f"cannot resume: the columns of {path} differ from this run's "
                    f"({len(names)} vs {len(columns)} columns)")
    for r in rows:
        r["step"] = int(r["step"])
    return [r for r in rows if r["step"] <= last_step], ""


class CSVHistory:
    """A CSV time history written by rank 0 and flushed after every row."""

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str],
        comm: MPI.Comm,
        resume_step: int | None = None,
    ) -> None:
        """Open the history (rank 0 writes).

        Args:
        path: the CSV file.
        columns: column names.
        comm: MPI communicator (rank 0 writes).
        resume_step: continue an existing file: keep its rows with ``step <= resume_step`` (the
            rows a checkpoint covers; later rows of an interrupted step are dropped) and append.
        """
        self.comm = comm
        self.columns = list(columns)
        self.rows: list[dict[str, Any]] = []
        self._fh = None
        if resume_step is not None:
            rows = None
            if comm.rank == 0:
                rows, err = _read_rows(Path(path), self.columns, resume_step)
                if err:
                    rows = err  # type: ignore[assignment]
            rows = comm.bcast(rows, root=0)
            if isinstance(rows, str):
                raise ValueError(rows)
            self.rows = rows
        if comm.rank == 0:
            self._fh = open(path, "w", newline="")  # noqa: SIM115
            self._writer = csv.DictWriter(self._fh, fieldnames=self.columns)
            self._writer.writeheader()
            for row in self.rows:
                self._writer.writerow({k: row.get(k, "") for k in self.columns})
            self._fh.flush()

    def append(self, row: dict[str, Any]) -> None:
        """Add one row (same values on every rank) and flush it to disk."""
        self.rows.append(dict(row))
        if self._fh is not None:
            self._writer.writerow({k: row.get(k, "") for k in self.columns})
            self._fh.flush()

    def column(self, name: str) -> np.ndarray:
        """All values of a column so far."""
        return np.array([r[name] for r in self.rows], dtype=float)

    def close(self) -> None:
        """Close the file."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None


class FieldWriter:
    """XDMF series of displacement (P1), pressure (P1) and cell fields (DG0), flushed per step."""

    def __init__(
        self,
        path: str | Path,
        mesh: dolfinx.mesh.Mesh,
        cell_tags: dolfinx.mesh.MeshTags | None = None,
    ) -> None:
        import basix.ufl

        self.mesh = mesh
        self.xdmf = dolfinx.io.XDMFFile(mesh.comm, str(path), "w")
        self.xdmf.write_mesh(mesh)
        if cell_tags is not None:
            cell_tags.name = "region"
            self.xdmf.write_meshtags(cell_tags, mesh.geometry)
        gdim = mesh.geometry.dim
        self.V1 = dolfinx.fem.functionspace(
            mesh, basix.ufl.element("Lagrange", mesh.basix_cell(), 1, shape=(gdim,))
        )
        self.Q1 = dolfinx.fem.functionspace(mesh, ("Lagrange", 1))
        self.D0 = dolfinx.fem.functionspace(mesh, ("DG", 0))
        self._fields: dict[str, tuple[dolfinx.fem.Function, list[tuple[Any, Any]]]] = {}
        self.u1 = dolfinx.fem.Function(self.V1, name="u")
        self.p1 = dolfinx.fem.Function(self.Q1, name="p")

    def add_cell_field(self, name: str, expr: Any, cells: np.ndarray | None = None) -> None:
        """A UFL expression written as a cell-wise (DG0, cell midpoint) field.

        Calling again with the same ``name`` adds another part (e.g. the same quantity with the
        law of another region on that region's cells); cells outside every part are 0.
        """
        import ufl

        if name not in self._fields:
            self._fields[name] = (dolfinx.fem.Function(self.D0, name=name), [])
        if isinstance(expr, ufl.constantvalue.ScalarValue | ufl.constantvalue.Zero):
            # A constant (e.g. no Donnan pressure in a tissue without fixed charges) has no mesh
            # to build an Expression on: its cells are set directly.
            self._fields[name][1].append((float(expr), cells))
            return
        pts = self.D0.element.interpolation_points
        self._fields[name][1].append((dolfinx.fem.Expression(expr, pts), cells))

    def write(self, t: float, u: dolfinx.fem.Function, p: dolfinx.fem.Function) -> None:
        """Interpolate and write every field at time ``t`` (collective), then flush."""
        self.u1.interpolate(u)
        self.p1.interpolate(p)
        self.xdmf.write_function(self.u1, t)
        self.xdmf.write_function(self.p1, t)
        for f, parts in self._fields.values():
            f.x.array[:] = 0.0
            for expr, cells in parts:
                if isinstance(expr, float):
                    dofs = slice(None) if cells is None else self.D0.dofmap.list[cells].ravel()
                    f.x.array[dofs] = expr
                elif cells is None:
                    f.interpolate(expr)
                else:
                    f.interpolate(expr, cells0=cells)
            self.xdmf.write_function(f, t)
        self.xdmf.flush()

    def close(self) -> None:
        """Close the file (collective)."""
        self.xdmf.close()
