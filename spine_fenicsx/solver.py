"""A thin PETSc SNES wrapper around dolfinx forms, with room for discrete (non-UFL) contributions.

One problem = one residual form F(w; v) on one function space, its exact Jacobian (``ufl.derivative``),
Dirichlet conditions and, optionally, discrete contributions (line elements, distributing couplings,
contact) that add their own residual and Jacobian terms into the same PETSc system.

Defaults live in :data:`DEFAULT_PETSC_OPTIONS`; they are overridden by the ``[solver.petsc]`` table of
a config file and then by the PETSc command line / ``PETSC_OPTIONS`` (``-<prefix>snes_rtol 1e-8``).
``solve()`` never raises on divergence: it returns a :class:`SolveRecord`.

Two nonlinear methods (``SolverConfig.method``, docs/model.md §6.3):

- ``"newton"``: PETSc SNES Newton, a new Jacobian and a new MUMPS LU factorisation every iteration
  (the configuration of release 1; kept as the baseline of ``benchmarks/bench_solver.py``);
- ``"reuse"`` (default): the same Newton iteration, but the factorisation is kept while it still
  contracts the residual fast (a chord step), with a safeguard that throws away a chord step which
  does not reduce the residual and redoes it with a new Jacobian. It converges to the same
  tolerances (``snes_rtol``, ``snes_atol``, ``snes_stol``) and so to the same solution.

Method ``reuse`` can also solve a reduced system (:attr:`SNESProblem.reduction`, the rigid
vertebrae of ``[materials] bone``; spine_fenicsx.rigid, docs/model.md §6.4).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from spine_fenicsx import _compat  # noqa: F401

# isort: split

import dolfinx  # noqa: E402
import dolfinx.fem.petsc  # noqa: E402
import ufl  # noqa: E402
from petsc4py import PETSc  # noqa: E402

from spine_fenicsx import runlog  # noqa: E402
from spine_fenicsx.config import (  # noqa: E402
    PREDICTOR_RTOL,
    REUSE_CONTRACTION,
    SOLVER_METHODS,
)
from spine_fenicsx.kinematics import rotation_matrix, skew  # noqa: E402

#: Solver defaults (one place). Newton with full steps (basic line search) and a MUMPS LU solve.
#: Tolerances: relative residual 1e-10, absolute 1e-11 (residual rows are N and mm^3/s).
DEFAULT_PETSC_OPTIONS: dict[str, Any] = {
    "snes_type": "newtonls",
    "snes_linesearch_type": "basic",
    "snes_rtol": 1e-10,
    "snes_atol": 1e-11,
    # Converged also when the Newton update is below 1e-10 of the state: the residual of stiff
    # (bone) regions has a round-off floor above any fixed absolute tolerance.
    "snes_stol": 1e-10,
    "snes_max_it": 12,
    "snes_divergence_tolerance": 1e8,
    "ksp_type": "preonly",
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
    # MUMPS: more working space, no error on near-singular pivots of the saddle-point system.
    "mat_mumps_icntl_14": 200,
    "mat_mumps_icntl_24": 1,
}


#: Nonlinear methods (``SolverConfig.method``) and the ``reuse`` threshold: defined with the
#: configuration (spine_fenicsx.config), so that the config's choices and default are these.
METHODS = SOLVER_METHODS

#: ``reuse``: at most this many updates (Newton and chord, accepted or thrown away) per solve.
REUSE_MAX_UPDATES = 40
#: SNES's reason for a NaN/Inf residual (-4): DIVERGED_FNORM_NAN before PETSc 3.21,
#: DIVERGED_FUNCTION_NANORINF after.
DIVERGED_NAN = int(getattr(PETSc.SNES.ConvergedReason, "DIVERGED_FUNCTION_NANORINF",
                           getattr(PETSc.SNES.ConvergedReason, "DIVERGED_FNORM_NAN", -4)))


class DiscreteContribution(Protocol):
    """Residual/Jacobian terms that UFL cannot express (line elements, couplings, contact).

    Both methods are collective (called on every rank). They add into the PETSc objects with
    *global* indices and ``ADD_VALUES``; the caller finishes the assembly. ``x`` is the current
    iterate as a ghosted PETSc vector whose ghosts are up to date.
    """

    def add_residual(self, x: PETSc.Vec, b: PETSc.Vec) -> None:  # noqa: D102
        ...

    def add_jacobian(self, x: PETSc.Vec, A: PETSc.Mat) -> None:  # noqa: D102
        ...

    def coupled_dofs(self) -> list[np.ndarray]:
        """Global dof sets whose entries couple densely in the Jacobian (for preallocation)."""
        ...


@dataclass
class SolveRecord:
    """What one nonlinear solve did.

    Attributes:
        converged: SNES converged reason > 0 and the state passed the admissibility check.
        reason: PETSc SNES converged reason (negative = diverged).
        reason_name: readable name of ``reason``.
        iterations: Newton iterations taken.
        residual_norms: residual 2-norm before each iteration and after the last.
        wall_time: seconds spent in ``solve``.
        message: why it failed, when it did.
        factorizations: new Jacobians assembled and factorised (= ``iterations`` for ``newton``;
            -1: not reported, then :attr:`effort` is ``iterations``).
        rejected: chord updates thrown away (``reuse``): they did not reduce the residual.
        linear_solves: linear solves (accepted and thrown-away updates).
        predictor_factorizations: factorisations of the rigid-vertebra predictor's reduced
            system (``reuse`` with :attr:`SNESProblem.predictor`; not in ``factorizations``).
        predictor_updates: the predictor's accepted updates (not in ``iterations``).
        predictor_residual: the norm of the rigid-vertebra part of the residual at the start
            of the solve (``reuse`` with the predictor; nan without it).
    """

    converged: bool
    reason: int
    reason_name: str
    iterations: int
    residual_norms: list[float] = field(default_factory=list)
    wall_time: float = 0.0
    message: str = ""
    factorizations: int = -1
    rejected: int = 0
    linear_solves: int = 0
    predictor_factorizations: int = 0
    predictor_updates: int = 0
    predictor_residual: float = math.nan

    @property
    def effort(self) -> int:
        """What the step controller counts: the factorisations (Newton: the iterations)."""
        return self.factorizations if self.factorizations >= 0 else self.iterations


_REASONS = {
    v: k
    for k, v in vars(PETSc.SNES.ConvergedReason).items()
    if isinstance(v, int) and not k.startswith("_")
}


def reason_name(reason: int) -> str:
    """Return the PETSc name of a SNES converged reason."""
    return _REASONS.get(reason, str(reason))


class SNESProblem:
    """Newton solve of F(w; v) = 0 with PETSc SNES.

    Args:
        F: residual form (UFL), linear in its test function.
        w: the unknown (a dolfinx Function); on return it holds the solution.
        bcs: Dirichlet conditions on ``w``'s space.
        prefix: PETSc options prefix (unique, non-empty, ends with ``_``).
        petsc_options: options merged over :data:`DEFAULT_PETSC_OPTIONS`; the command line wins.
        contributions: discrete terms added to the residual and Jacobian.
        J: Jacobian form; default ``ufl.derivative(F, w)`` (exact).
        form_compiler_options, jit_options: passed to dolfinx.
        method: ``"reuse"`` (default) or ``"newton"``; see the module docstring.
        reuse_contraction: ``reuse``: keep the factorisation after an update that cut the
            residual to at most this fraction (default :data:`REUSE_CONTRACTION`).
    """

    def __init__(
        self,
        F: ufl.Form,
        w: dolfinx.fem.Function,
        bcs: Sequence[dolfinx.fem.DirichletBC] = (),
        *,
        prefix: str,
        petsc_options: Mapping[str, Any] | None = None,
        contributions: Sequence[DiscreteContribution] = (),
        J: ufl.Form | None = None,
        form_compiler_options: dict | None = None,
        jit_options: dict | None = None,
        method: str = "reuse",
        reuse_contraction: float = REUSE_CONTRACTION,
    ) -> None:
        if not prefix or not prefix.endswith("_"):
            raise ValueError(f"solver prefix: got {prefix!r}; a non-empty string ending in '_'")
        if method not in METHODS:
            raise ValueError(f"solver method: got {method!r}; allowed: {', '.join(METHODS)}")
        self.method = method
        if not 0.0 < reuse_contraction < 1.0:
            raise ValueError(f"solver reuse_contraction: got {reuse_contraction!r}; in (0, 1)")
        self.reuse_contraction = reuse_contraction
        self.w = w
        self.bcs = list(bcs)
        self.contributions = list(contributions)
        self.prefix = prefix
        if J is None:
            J = ufl.derivative(F, w, ufl.TrialFunction(w.function_space))
        with runlog.compiling(w.function_space.mesh.comm):  # a notice if not cached yet
            self._F = dolfinx.fem.form(
                F, form_compiler_options=form_compiler_options, jit_options=jit_options
            )
            self._J = dolfinx.fem.form(
                J, form_compiler_options=form_compiler_options, jit_options=jit_options
            )
        self.A = dolfinx.fem.petsc.create_matrix(self._J)
        if self.contributions:
            # Discrete elements couple dofs outside the form's sparsity: let PETSc allocate them
            # once (the structure is then kept across Jacobian assemblies).
            self.A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        self.b = dolfinx.fem.petsc.create_vector(w.function_space)
        self.x = dolfinx.fem.petsc.create_vector(w.function_space)
        comm = w.function_space.mesh.comm
        self.snes = PETSc.SNES().create(comm)
        self.snes.setOptionsPrefix(prefix)
        self.A.setOptionsPrefix(f"{prefix}A_")
        self.snes.setFunction(self._residual, self.b)
        self.snes.setJacobian(self._jacobian, self.A)
        merged = dict(DEFAULT_PETSC_OPTIONS)
        merged.update(petsc_options or {})
        set_keys = _put_defaults(prefix, merged)
        opts = PETSc.Options()
        #: The options in effect (as strings), the command line's where it gave them.
        self.options: dict[str, Any] = {k: opts.getString(f"{prefix}{k}") for k in merged}
        self.snes.setFromOptions()
        self.snes.getKSP().setFromOptions()
        _drop_defaults(set_keys)
        self._norms: list[float] = []
        self.snes.setMonitor(lambda _s, _it, norm: self._norms.append(float(norm)))
        self._bc_dofs = self._collect_bc_dofs()
        self._dx = self.x.duplicate()
        self._scratch = self.b.duplicate()  # for _bcs_hold
        self._b_kept = self.b.duplicate()  # reuse: the residual before an update
        #: Optional ``f(x, dx)`` called before each update ``x <- x - dx`` of method ``reuse``;
        #: it may change ``dx`` in place (collective), e.g. :class:`RigidRotationCorrection`.
        self.update_correction: Callable[[PETSc.Vec, PETSc.Vec], None] | None = None
        #: Optional restriction of the system to rigid bodies (method ``reuse``;
        #: :class:`spine_fenicsx.rigid.RigidBodyReduction`): each update solves the reduced
        #: system and the convergence tests use the reduced residual.
        self.reduction: Any = None
        #: Optional rigid-vertebra predictor (method ``reuse``, full system only): before the
        #: Newton updates of a solve, the system restricted to rigid vertebrae
        #: (:class:`spine_fenicsx.rigid.RigidBodyReduction` over the same full residual) is
        #: solved to ``predictor_rtol`` of its first residual; it turns the stiff vertebrae
        #: with cheap factorisations, and the full updates then only add the bone's strain.
        self.predictor: Any = None
        self.predictor_rtol = PREDICTOR_RTOL
        #: The Jacobian form the predictor assembles (None: the full one; see
        #: :meth:`set_predictor_jacobian`).
        self._J_predictor: Any = None
        self._form_options = (form_compiler_options, jit_options)
        #: Counters of the last solve's predictor (reduced factorisations, updates).
        self.predictor_stats: tuple[int, int] = (0, 0)
        #: The norm of the residual's rigid-vertebra part at the start of the last solve.
        self.predictor_residual = math.nan
        #: With the predictor: keep the full and the reduced factorisation (and the reduced
        #: matrix) from solve to solve, so that MUMPS analyses each pattern once per run and
        #: Tᵀ J T reuses its symbolic product; False frees each before the other is made, so
        #: that the peak memory stays that of one full factorisation
        #: (``[solver] keep_factorisations``, docs/model.md §6.3).
        self.keep_factorisations = False

    def set_predictor_jacobian(self, F: ufl.Form) -> None:
        """Let the predictor assemble the Jacobian of ``F`` instead of the full one.

        In the spine, ``F`` is the residual without the bone, which the predictor holds rigid:
        on a rigid motion the bone's element matrices give only the turn of its nodal forces
        (of the order of its stress, not of its modulus; docs/model.md §6.3), and they are about
        half the cost of a Jacobian assembly (0.64 of 1.42 s on the default mesh). The
        predictor's Newton is then a quasi-Newton one: its updates still reduce the full
        residual (or are undone), and the solution, made by the full updates that follow, is
        unchanged. The form's sparsity must be within the full one's (it is assembled into the
        same matrix). Collective.
        """
        fco, jit = self._form_options
        J = ufl.derivative(F, self.w, ufl.TrialFunction(self.w.function_space))
        with runlog.compiling(self.w.function_space.mesh.comm):
            self._J_predictor = dolfinx.fem.form(J, form_compiler_options=fco, jit_options=jit)

    def preallocate(self) -> None:
        """Preallocate the Jacobian for the forms plus the dense blocks of the discrete terms.

        Call once after adding contributions whose :meth:`DiscreteContribution.coupled_dofs`
        reach outside the form's sparsity (line elements, contact pairs).
        """
        blocks = [b for c in self.contributions for b in c.coupled_dofs()]
        # the form's structure: one assembly (dolfinx's create_matrix only preallocates)
        dolfinx.fem.petsc.assemble_matrix(self.A, self._J, self.bcs, diag=1.0)
        _preallocate(self.A, blocks, self._J, self.bcs)

    # -- assembly -------------------------------------------------------------------------------
    def _collect_bc_dofs(self) -> np.ndarray:
        """Global indices of the Dirichlet dofs owned by this rank."""
        V = self.w.function_space
        imap = V.dofmap.index_map
        bs = V.dofmap.index_map_bs
        n_owned = imap.size_local * bs
        owned: list[np.ndarray] = []
        for bc in self.bcs:
            dofs, first_ghost = bc.dof_indices()
            dofs = dofs[:first_ghost]
            owned.append(dofs[dofs < n_owned])
        local = np.unique(np.concatenate(owned)) if owned else np.zeros(0, dtype=np.int32)
        start = imap.local_range[0] * bs
        return (local + start).astype(PETSc.IntType)

    def _assign(self, x: PETSc.Vec) -> None:
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with x.localForm() as xl:
            self.w.x.array[:] = xl.array_r

    def _residual(self, _snes: PETSc.SNES, x: PETSc.Vec, b: PETSc.Vec) -> None:
        self._assign(x)
        with b.localForm() as bl:
            bl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, self._F)
        if self.method == "newton" or not self._bcs_hold(x):
            dolfinx.fem.petsc.apply_lifting(b, [self._J], bcs=[self.bcs], x0=[x], alpha=-1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if self.contributions:
            for c in self.contributions:
                c.add_residual(x, b)
            b.assemblyBegin()
            b.assemblyEnd()
        dolfinx.fem.petsc.set_bc(b, self.bcs, x0=x, alpha=-1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def _bcs_hold(self, x: PETSc.Vec) -> bool:
        """True when ``x`` equals the Dirichlet values on every Dirichlet dof (collective).

        Then the lifting term J (g - x) of the residual is zero and need not be assembled: it
        computes the element Jacobians of every cell with a Dirichlet dof, which here is all the
        bone (its pressure dofs are fixed), as costly as a Jacobian assembly of the bone. Newton
        iterates keep x = g there (the Dirichlet rows of the update are zero).
        """
        if not self.bcs:
            return True
        r = self._scratch
        with r.localForm() as rl:
            rl.set(0.0)
        dolfinx.fem.petsc.set_bc(r, self.bcs, x0=x, alpha=-1.0)
        return r.norm(PETSc.NormType.NORM_INFINITY) == 0.0

    def _jacobian(self, _snes: PETSc.SNES, x: PETSc.Vec, A: PETSc.Mat, _P: PETSc.Mat,
                  form: Any = None) -> None:
        form = self._J if form is None else form
        self._assign(x)
        A.zeroEntries()
        if not self.contributions:
            dolfinx.fem.petsc.assemble_matrix(A, form, self.bcs, diag=1.0)
            A.assemble()
            return
        dolfinx.fem.petsc.assemble_matrix(A, form, self.bcs, diag=0.0)
        A.assemble(PETSc.Mat.AssemblyType.FLUSH)
        for c in self.contributions:
            c.add_jacobian(x, A)
        A.assemble()
        # Dirichlet rows and columns of the discrete terms: identity, as for the forms.
        A.zeroRowsColumns(self._bc_dofs, diag=1.0)

    # -- evaluation helpers for tests and diagnostics --------------------------------------------
    def residual_vector(self) -> PETSc.Vec:
        """Return the residual at the current ``w`` (Dirichlet rows hold w - g)."""
        self.w.x.petsc_vec.copy(self.x)
        self._residual(self.snes, self.x, self.b)
        return self.b

    def jacobian_matrix(self) -> PETSc.Mat:
        """Return the Jacobian at the current ``w``."""
        self.w.x.petsc_vec.copy(self.x)
        self._jacobian(self.snes, self.x, self.A, self.A)
        return self.A

    # -- solve ----------------------------------------------------------------------------------
    def solve(self) -> SolveRecord:
        """Run Newton from the current ``w`` (with Dirichlet values imposed first)."""
        t0 = time.perf_counter()
        for bc in self.bcs:
            bc.set(self.w.x.array)
        self.w.x.scatter_forward()
        self.w.x.petsc_vec.copy(self.x)
        if self.method == "reuse":
            return self._solve_reuse(t0)
        self._norms = []
        message = ""
        try:
            self.snes.solve(None, self.x)
        except PETSc.Error as err:  # e.g. a failed factorisation
            message = f"PETSc error during the Newton solve: {err}"
        self.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        self._assign(self.x)
        reason = int(self.snes.getConvergedReason()) if not message else -100
        norms = list(self._norms)
        if any(not math.isfinite(v) for v in norms):
            message = message or "the residual became NaN/Inf"
            reason = min(reason, DIVERGED_NAN)
        rec = SolveRecord(
            converged=reason > 0 and not message,
            reason=reason,
            reason_name=reason_name(reason) if reason != -100 else "PETSC_ERROR",
            iterations=int(self.snes.getIterationNumber()),
            residual_norms=norms,
            wall_time=time.perf_counter() - t0,
            message=message,
        )
        rec.factorizations = rec.linear_solves = rec.iterations
        if not rec.converged and not rec.message:
            rec.message = f"SNES did not converge ({rec.reason_name}) after {rec.iterations} its"
        return rec

    def _solve_reuse(self, t0: float) -> SolveRecord:
        """Newton with a kept factorisation (method ``reuse``), from ``self.x``.

        Each update solves J_k dx = F(x) with the MUMPS factorisation of the last Jacobian
        assembled, J_k. The first update is a Newton update; a new Jacobian is assembled and
        factorised before a later update unless the previous one cut the residual to at most
        :data:`REUSE_CONTRACTION` of what it was; an update with a kept Jacobian that does not
        reduce the residual is thrown away and redone with a new one. The convergence
        tests are those of PETSc's SNES (``snes_atol``, ``snes_rtol`` relative to the first
        residual, ``snes_stol`` on the update, ``snes_divergence_tolerance``), so the converged
        state meets the same tolerances as with ``newton``.
        """
        opt = self.options
        rtol, atol = float(opt["snes_rtol"]), float(opt["snes_atol"])
        stol, divtol = float(opt["snes_stol"]), float(opt["snes_divergence_tolerance"])
        max_fac = int(opt["snes_max_it"])
        ksp, x, b, dx = self.snes.getKSP(), self.x, self.b, self._dx
        red = self.reduction
        if red is None:
            ksp.setOperators(self.A)
        C = PETSc.SNES.ConvergedReason

        def rnorm() -> float:  # the norm the tests use: of the reduced residual, if reduced
            return float((b if red is None else red.restrict(x, b)).norm())

        self._residual(self.snes, x, b)
        norms = [rnorm()]
        r0 = norms[0]
        its = nfac = nrej = nsolve = 0
        reason, message = 0, ""
        self.predictor_stats = (0, 0)
        self.predictor_residual = math.nan
        keep = self.keep_factorisations
        if red is None and self.predictor is not None and r0 > atol:
            # Free the full factorisation while the reduced one lives, and the reduced one and
            # its matrix after the prediction: the peak memory stays that of one full
            # factorisation (the next full update factorises anew anyway; the cost is one
            # symbolic analysis and one symbolic product Tᵀ J T per solve). With
            # keep_factorisations both stay, and so do their symbolic analyses.
            if not keep:
                ksp.reset()
            try:
                self.predictor_stats = self._predict(atol)
                norms.append(rnorm())
            except PETSc.Error as err:  # reported like a failed full linear solve (below)
                reason = C.DIVERGED_LINEAR_SOLVE
                message = f"PETSc error in the predictor's linear solve: {err}"
            finally:
                if not keep:
                    if getattr(self, "_pksp", None) is not None:
                        self._pksp.reset()
                    self.predictor.release_matrix()
                ksp.setOperators(self.A)
        # Every solve starts with a new Jacobian: its first update from the last state overshoots
        # (each load step turns the stiff vertebrae), so a kept factorisation would be thrown
        # away there anyway, and a solve then depends on its start state only (a resumed run
        # repeats the uninterrupted one; docs/model.md §6.3).
        refresh = True
        while not reason:  # a predictor error (above) skips the updates
            rn = norms[-1]
            if not math.isfinite(rn):
                reason, message = DIVERGED_NAN, "the residual became NaN/Inf"
            elif rn <= atol:
                reason = C.CONVERGED_FNORM_ABS
            elif rn <= rtol * r0:
                reason = C.CONVERGED_FNORM_RELATIVE
            elif divtol > 0 and rn > divtol * r0:
                reason = C.DIVERGED_DTOL
            elif nsolve >= REUSE_MAX_UPDATES or (refresh and nfac >= max_fac):
                reason = C.DIVERGED_MAX_IT
                message = (f"no convergence after {nsolve} updates ({nfac} factorisations; "
                           f"limits {REUSE_MAX_UPDATES} updates, snes_max_it = {max_fac} "
                           "factorisations)")
            if reason:
                break
            fresh = refresh
            try:
                if fresh:
                    self._jacobian(self.snes, x, self.A, self.A)
                    nfac += 1
                    if red is not None:
                        ksp.setOperators(red.reduce_matrix(x, self.A, b))
                if red is None:
                    ksp.solve(b, dx)  # a new matrix state -> a new factorisation
                else:
                    ksp.solve(red.br, red.dq)
                    red.prolong(x, red.dq, dx)
            except PETSc.Error as err:  # e.g. a failed factorisation
                reason, message = C.DIVERGED_LINEAR_SOLVE, f"PETSc error in the linear solve: {err}"
                break
            nsolve += 1
            if self.update_correction is not None and red is None:
                self.update_correction(x, dx)
            b.copy(self._b_kept)
            x.axpy(-1.0, dx)
            self._residual(self.snes, x, b)
            rnew = rnorm()
            ratio = rnew / rn if rn > 0 else 0.0
            if not fresh and not ratio <= 1.0:  # a kept Jacobian made it worse: redo the update
                x.axpy(1.0, dx)
                self._b_kept.copy(b)
                if red is not None:
                    red.restrict(x, b)
                nrej += 1
                refresh = True
                continue
            its += 1
            norms.append(rnew)
            refresh = not ratio <= self.reuse_contraction
            if dx.norm() <= stol * x.norm():
                reason = C.CONVERGED_SNORM_RELATIVE
                break
        self.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        self._assign(self.x)
        rec = SolveRecord(
            converged=reason > 0,
            reason=int(reason),
            reason_name=reason_name(int(reason)),
            iterations=its,
            residual_norms=norms,
            wall_time=time.perf_counter() - t0,
            message=message,
            factorizations=nfac,
            rejected=nrej,
            linear_solves=nsolve,
            predictor_factorizations=self.predictor_stats[0],
            predictor_updates=self.predictor_stats[1],
            predictor_residual=self.predictor_residual,
        )
        if not rec.converged and not rec.message:
            rec.message = f"the Newton solve did not converge ({rec.reason_name}) after {its} its"
        return rec

    def _predictor_ksp(self) -> PETSc.KSP:
        """The LU solver of the predictor's reduced system (its own factorisation).

        It takes the full system's direct-solve options (:func:`direct_solve_options`), under
        the prefix ``<prefix>predictor_`` (where the command line can set them apart).
        """
        ksp = getattr(self, "_pksp", None)
        if ksp is None:
            ksp = PETSc.KSP().create(self.w.function_space.mesh.comm)
            pre = f"{self.prefix}predictor_"
            ksp.setOptionsPrefix(pre)
            set_keys = _put_defaults(pre, direct_solve_options(self.options))
            ksp.setFromOptions()
            _drop_defaults(set_keys)
            self._pksp = ksp
        return ksp

    def _predict(self, atol: float) -> tuple[int, int]:
        """Turn the vertebrae first: Newton on the rigid-vertebra restriction of the system.

        Updates ``self.x`` (and ``self.b``, the full residual there) until the restricted
        residual is at most :attr:`predictor_rtol` of its first value, with the same kept
        factorisation rule as the full updates: an update with a new factorisation is kept
        even if the residual grows (the first one of a step overshoots), a chord update that
        does not reduce it is undone and redone with a new factorisation, and a NaN residual
        after a new factorisation is undone and ends the prediction; at most 6 factorisations
        and ``REUSE_MAX_UPDATES // 2`` updates. Returns (factorisations, accepted updates).
        Collective.
        """
        pr, ksp = self.predictor, self._predictor_ksp()
        x, b, dx = self.x, self.b, self._dx
        rn = float(pr.restrict(x, b).norm())
        self.predictor_residual = rn
        target = max(self.predictor_rtol * rn, atol)
        nfac = nupd = tries = 0
        refresh = True
        while rn > target and tries < REUSE_MAX_UPDATES // 2 and (not refresh or nfac < 6):
            fresh = refresh
            if fresh:
                self._jacobian(self.snes, x, self.A, self.A, form=self._J_predictor)
                nfac += 1
                ksp.setOperators(pr.reduce_matrix(x, self.A, b))
            ksp.solve(pr.br, pr.dq)
            pr.prolong(x, pr.dq, dx)
            tries += 1
            b.copy(self._b_kept)
            x.axpy(-1.0, dx)
            self._residual(self.snes, x, b)
            rnew = float(pr.restrict(x, b).norm())
            if not math.isfinite(rnew) or (not fresh and not rnew <= rn):  # undo it
                x.axpy(1.0, dx)
                self._b_kept.copy(b)
                pr.restrict(x, b)
                if fresh:
                    break
                refresh = True
                continue
            nupd += 1
            refresh = not rnew <= self.reuse_contraction * rn
            rn = rnew
        return nfac, nupd

    def destroy(self) -> None:
        """Free the PETSc objects (collective)."""
        if getattr(self, "_pksp", None) is not None:
            self._pksp.destroy()
        for obj in (self.snes, self.A, self.b, self.x):
            obj.destroy()
        # The predictor's reduction too: its T, and its reduced matrix if kept
        # (keep_factorisations), else each spine run left them behind in a process that runs
        # several (the benchmark's four simulations, refine, sweep).
        for red in (self.reduction, self.predictor):
            if red is not None:
                red.destroy()


def direct_solve_options(options: Mapping[str, Any] = DEFAULT_PETSC_OPTIONS) -> dict[str, Any]:
    """The direct-solve part of solver options: KSP, PC and factor types and the MUMPS controls.

    Of :data:`DEFAULT_PETSC_OPTIONS`' such keys, the values in ``options`` (the predictor's
    reduced system and ``benchmarks/bench_linear.py`` solve with the solver's own LU).
    """
    return {k: options[k] for k in DEFAULT_PETSC_OPTIONS
            if k in options and (k in ("ksp_type", "pc_type", "pc_factor_mat_solver_type")
                                 or k.startswith("mat_mumps_"))}


def _put_defaults(prefix: str, defaults: Mapping[str, Any]) -> list[str]:
    """Write ``defaults`` under ``prefix`` where the command line has not set them.

    Into PETSc's options database (the command line and ``PETSC_OPTIONS`` win); returns the keys
    written, for :func:`_drop_defaults`.
    """
    opts = PETSc.Options()
    written = []
    for k, v in defaults.items():
        key = f"{prefix}{k}"
        if not opts.hasName(key):  # the command line / PETSC_OPTIONS wins
            opts[key] = v
            written.append(key)
    return written


def _drop_defaults(keys: Sequence[str]) -> None:
    """After ``setFromOptions``: remove the keys :func:`_put_defaults` wrote, except the MUMPS ones.

    PETSc reads the MUMPS controls when it creates the factor (the first factorisation), not in
    setFromOptions, so they stay. Until 2026-12-24 they were removed too, and ICNTL(14) and
    ICNTL(24) never reached MUMPS.
    """
    opts = PETSc.Options()
    for key in keys:
        if "mat_mumps_" not in key:
            del opts[key]


def solver_label(solver: Any) -> str:
    """The nonlinear method of a ``[solver]`` config as the gold files name it.

    'newton', 'reuse', 'reuse+rotation' (method reuse with the rotation correction), each
    ``reuse`` one with '+predictor' when the rigid-vertebra predictor is on (the spine model with
    deformable bone, the only one that uses it), and '-full' after it with the predictor's full
    Jacobian (``predictor_jacobian = "full"``; the counts of '+predictor' before the bone-free
    Jacobian of 2026-12-24 are those of '+predictor-full').
    """
    label = str(solver.method)
    if solver.method == "reuse" and getattr(solver, "rotation_correction", False):
        label = "reuse+rotation"
    if solver.method == "reuse" and getattr(solver, "predictor", "none") == "rigid":
        label += "+predictor"
        if getattr(solver, "predictor_jacobian", "soft-tissue") == "full":
            label += "-full"
    return label


class RigidRotationCorrection:
    """Turn the linearised rotation of each stiff body in a Newton update into a finite one.

    A load step turns the vertebrae. The Newton update moves a node of a turning body by
    a + ω × r, a linearised rotation, which stretches the body at second order (|ω|² |r| / 2);
    with bone 10⁴ times stiffer than the disc, that stretch dominates the next residual, and two
    or three more updates undo it (docs/model.md §6.3). Before each update this correction fits
    a + ω × r to the update of each body's nodes (least squares, about the current centroid) and
    adds C(y) = (R(ω) − I − [ω]×)(y − c), so that the fitted part becomes the exact rigid motion.
    The deformational part of the update is kept as it is. The soft tissue between two bodies (the
    disc) gets the blend s C_upper + (1 − s) C_lower, with s going from 0 at the lower body to 1
    at the upper one, so the correction is continuous across the interfaces. Near convergence
    ω → 0 and the correction vanishes at second order, so the converged state solves the same
    equations.

    Args:
        comm: the mesh communicator (the fit sums over ranks).
        groups: per body, the owned W-local dof indices (n, 3) of its displacement nodes and
            their reference coordinates (n, 3).
        blends: per layer between bodies: owned dof indices (m, 3), reference coordinates (m, 3),
            the index in ``groups`` of the upper and of the lower body (-1: a fixed body) and the
            weights s (m,) of the upper one.
    """

    def __init__(self, comm: Any, groups: Sequence[tuple[np.ndarray, np.ndarray]],
                 blends: Sequence[tuple[np.ndarray, np.ndarray, int, int, np.ndarray]] = ()
                 ) -> None:
        self.comm = comm
        self.groups = [(np.asarray(i, dtype=np.int32).reshape(-1, 3),
                        np.asarray(X, dtype=float).reshape(-1, 3)) for i, X in groups]
        self.blends = [(np.asarray(i, dtype=np.int32).reshape(-1, 3),
                        np.asarray(X, dtype=float).reshape(-1, 3), int(up), int(lo),
                        np.asarray(w, dtype=float).reshape(-1)) for i, X, up, lo, w in blends]
        #: largest |ω| (rad) of the last call, for diagnostics
        self.last_angle = 0.0

    def __call__(self, x: PETSc.Vec, dx: PETSc.Vec) -> None:  # noqa: D102
        centre, omegas = self.fit(x, dx)
        self.apply(x, dx, centre, omegas)

    def fit(self, x: PETSc.Vec, dx: PETSc.Vec) -> tuple[np.ndarray, np.ndarray]:
        """Per body, the centroid c (current positions) and the fitted rotation ω of d = -dx.

        A degenerate fit (fewer than 3 nodes, a singular inertia) gives ω = 0.
        """
        xa, da = x.getArray(readonly=True), dx.getArray(readonly=True)
        ng = len(self.groups)
        first = np.zeros((ng, 7))
        ys, ds = [], []
        for k, (idx, X) in enumerate(self.groups):
            y, d = X + xa[idx], -da[idx]
            ys.append(y)
            ds.append(d)
            first[k] = [len(y), *y.sum(axis=0), *d.sum(axis=0)]
        first = self.comm.allreduce(first)
        centre = first[:, 1:4] / np.maximum(first[:, :1], 1.0)
        second = np.zeros((ng, 12))
        for k in range(ng):
            r = ys[k] - centre[k]
            M = np.eye(3) * np.einsum("ij,ij->", r, r) - r.T @ r
            second[k] = [*np.cross(r, ds[k]).sum(axis=0), *M.reshape(-1)]
        second = self.comm.allreduce(second)
        omegas = np.zeros((ng, 3))
        for k in range(ng):
            M = second[k, 3:].reshape(3, 3)
            if first[k, 0] < 3 or not np.all(np.isfinite(M)) or np.linalg.det(M) <= 0:
                continue
            omegas[k] = np.linalg.solve(M, second[k, :3])
        return centre, omegas

    def apply(self, x: PETSc.Vec, dx: PETSc.Vec, centre: np.ndarray, omegas: np.ndarray) -> None:
        """Add the second-order part of each body's rotation ω about c to the update d = -dx."""
        xa, da = x.getArray(readonly=True), dx.getArray()
        # per body: D = R(ω) − I − [ω]×, so that C(y) = (y − c) Dᵀ
        Ds = np.array([rotation_matrix(w) - np.eye(3) - skew(w) for w in omegas])
        self.last_angle = float(np.max(np.linalg.norm(omegas, axis=1), initial=0.0))

        def corr(k: int, y: np.ndarray) -> np.ndarray:
            return np.zeros_like(y) if k < 0 else (y - centre[k]) @ Ds[k].T

        for k, (idx, X) in enumerate(self.groups):
            da[idx] -= corr(k, X + xa[idx])  # the update d = -dx gains the correction
        for idx, X, up, lo, s in self.blends:
            y = X + xa[idx]
            da[idx] -= s[:, None] * corr(up, y) + (1.0 - s[:, None]) * corr(lo, y)


def _preallocate(A: PETSc.Mat, blocks: list[np.ndarray], form: Any, bcs: list) -> None:
    """Re-preallocate the Jacobian for the form's pattern plus dense blocks of discrete terms.

    Without it every new entry of a line element or contact pair outside the form's sparsity
    reallocates the whole PETSc matrix (minutes per Jacobian on the default spine mesh). The
    counts are upper bounds (duplicates counted twice); the structure is fixed by the first
    assembly and kept.
    """
    lo, hi = A.getOwnershipRange()
    A.assemble()
    ai, aj, _ = A.getValuesCSR()
    n = hi - lo
    diag = (aj >= lo) & (aj < hi)
    row = np.repeat(np.arange(n), np.diff(ai))
    d_nnz = np.bincount(row[diag], minlength=n).astype(np.int64)
    o_nnz = np.bincount(row[~diag], minlength=n).astype(np.int64)
    for b in blocks:
        b = np.unique(b)
        mine = b[(b >= lo) & (b < hi)]
        if mine.size == 0:
            continue
        nd = int(np.count_nonzero((b >= lo) & (b < hi)))
        d_nnz[mine - lo] += nd
        o_nnz[mine - lo] += b.size - nd
    d_nnz = np.minimum(d_nnz, n)
    o_nnz = np.minimum(o_nnz, A.getSize()[1] - n)
    A.setPreallocationNNZ((d_nnz.astype(PETSc.IntType), o_nnz.astype(PETSc.IntType)))
    A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
    # Fix the full structure now (the final assembly squeezes out unused room): the form's
    # entries, then explicit zeros in every block (contact pairs inactive now may close later).
    dolfinx.fem.petsc.assemble_matrix(A, form, bcs, diag=1.0)
    A.assemble(PETSc.Mat.AssemblyType.FLUSH)
    add = PETSc.InsertMode.ADD_VALUES
    for b in blocks:
        b = np.unique(b)
        mine = b[(b >= lo) & (b < hi)]
        if mine.size:
            A.setValues(mine.astype(PETSc.IntType), b.astype(PETSc.IntType),
                        np.zeros((mine.size, b.size)), addv=add)  # type: ignore[arg-type]
    A.assemble()
    A.zeroEntries()
