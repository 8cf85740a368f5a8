"""PETSc options on the command line: split them from ours, check them, initialise petsc4py.

``spine-fenicsx run standing -spine_snes_monitor`` passes ``-spine_snes_monitor`` to PETSc.
:func:`check_options` validates the values before any meshing: the type options against the
types PETSc has, the numeric options as numbers, and every option through PETSc's own
``setFromOptions`` on a throw-away SNES/KSP/PC of the same prefix.
"""

from __future__ import annotations

import sys


def split_petsc(argv: list[str]) -> tuple[list[str], list[str]]:
    """Separate PETSc options (single-dash words with an underscore) from the program's own."""
    ours, petsc = [], []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("-") and not a.startswith("--") and len(a) > 2 and "_" in a:
            petsc.append(a)
            if i + 1 < len(argv) and not argv[i + 1].startswith("-"):
                petsc.append(argv[i + 1])
                i += 1
        else:
            ours.append(a)
        i += 1
    return ours, petsc


def init_petsc(petsc_args: list[str]) -> None:
    """Initialise petsc4py with the PETSc options (after loading MPI for the PyPI wheel)."""
    import petsc4py

    from spine_fenicsx import _compat  # noqa: F401

    petsc4py.init([sys.argv[0], *petsc_args])


def _pairs(petsc_args: list[str]) -> list[tuple[str, str | None]]:
    out: list[tuple[str, str | None]] = []
    i = 0
    while i < len(petsc_args):
        key = petsc_args[i].lstrip("-")
        val = None
        if i + 1 < len(petsc_args) and not petsc_args[i + 1].startswith("-"):
            val = petsc_args[i + 1]
            i += 1
        out.append((key, val))
        i += 1
    return out


#: Option suffixes whose values name a PETSc type, and where the allowed names are.
_TYPE_OPTIONS = {
    "snes_type": ("SNES", "Type"),
    "ksp_type": ("KSP", "Type"),
    "pc_type": ("PC", "Type"),
    "snes_linesearch_type": ("SNESLineSearch", "Type"),
    "pc_factor_mat_solver_type": ("Mat", "SolverType"),
}
_NUMERIC = ("_rtol", "_atol", "_stol", "_max_it", "_maxit", "_lag_preconditioner",
            "_lag_jacobian", "_max_funcs", "_damping", "_restart", "_divtol")


def check_options(petsc_args: list[str]) -> str:
    """'' if the PETSc options are valid, else one line naming the option, value and the choice.

    Call after :func:`init_petsc`. Collective-safe: every rank checks the same arguments.
    """
    from petsc4py import PETSc

    for key, val in _pairs(petsc_args):
        for suffix, (cls, attr) in _TYPE_OPTIONS.items():
            if key.endswith(suffix) and val is not None:
                names = {v for k, v in vars(getattr(getattr(PETSc, cls), attr)).items()
                         if not k.startswith("_") and isinstance(v, str)}
                if val not in names:
                    return (f"PETSc option -{key} {val}: unknown {cls} type; allowed: "
                            f"{', '.join(sorted(names))}")
                break
        if key.endswith(_NUMERIC):
            if val is None:
                return f"PETSc option -{key} needs a numeric value"
            try:
                float(val)
            except ValueError:
                return f"PETSc option -{key} {val}: expected a number"
    # The rest through PETSc itself, on throw-away objects of each prefix given.
    prefixes = sorted({k.split("snes_")[0] for k, _ in _pairs(petsc_args) if "snes_" in k}
                      | {k.split("ksp_")[0] for k, _ in _pairs(petsc_args) if "ksp_" in k}
                      | {k.split("pc_")[0] for k, _ in _pairs(petsc_args) if "pc_" in k})
    for pre in prefixes:
        snes = PETSc.SNES().create(PETSc.COMM_SELF)
        try:
            snes.setOptionsPrefix(pre)
            snes.setFromOptions()
            snes.getKSP().setFromOptions()
        except PETSc.Error as e:
            why = str(e).strip().splitlines()[-1].lstrip("[0] ") if str(e).strip() else e
            return f"PETSc options with prefix -{pre}: rejected by PETSc ({why})"
        finally:
            snes.destroy()
    return ""


def forget(petsc_args: list[str]) -> None:
    """Remove the options from PETSc's database (a refused run: no 'unused option' warning)."""
    from petsc4py import PETSc

    opts = PETSc.Options()
    for key, _ in _pairs(petsc_args):
        opts.delValue(key)


__all__ = ["check_options", "forget", "init_petsc", "split_petsc"]
