"""One spine Jacobian, several linear solvers: MUMPS LU against block-preconditioned Krylov.

Issue 13 asks whether a fieldsplit (Schur) preconditioner with algebraic multigrid on the
displacement block can replace the LU factorisation. This benchmark answers the first question
before any solver is rewritten: on the Jacobian of the first Newton update of a spine step, how
many Krylov iterations and how much time does each preconditioner need to reach a relative
residual of 1e-8 (the Newton updates need about that), against one MUMPS factorisation and solve?

    .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/bench_linear.py --level coarse
    .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/bench_linear.py --sim rom --case extension

The system is the one the solver factorises: the mixed u-p Jacobian with the line elements,
couplings and contact (its Dirichlet rows are identity rows). The displacement block gets the six
rigid-body modes of its nodes as GAMG's near-nullspace (composed on the field's IS, which
PCFIELDSPLIT passes to the block). Each configuration prints: iterations, converged reason, the
true relative residual |b - A x| / |b|, setup and solve time (s), and the time relative to LU.
No assertion: this is a measurement, not a test.

The "two-level" configurations (:class:`RigidTwoLevel`) need the rigid-vertebra predictor of the
default solver configuration; their last column gives the smoother block's and the coarse system's
sizes and the smoother's inner iterations per application. The "p-multigrid" configurations
(:func:`p1_prolongation`, :func:`setup_pmg`) take P1 displacements and the whole P1 pressure as
the coarse space of a two-level PCMG with a Galerkin coarse operator.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _block(name: str, pc: str) -> dict[str, object]:
    """Options of one fieldsplit block: one application of ``pc`` (MUMPS for ``lu``)."""
    out: dict[str, object] = {f"fieldsplit_{name}_ksp_type": "preonly",
                              f"fieldsplit_{name}_pc_type": pc}
    if pc == "lu":
        out[f"fieldsplit_{name}_pc_factor_mat_solver_type"] = "mumps"
    return out


def _schur(u: str, p: str, **extra: object) -> dict[str, object]:
    """FGMRES with a full Schur factorisation: ``u`` on the displacement block, ``p`` on the
    ``selfp`` approximation of the Schur complement."""
    return {"ksp_type": "fgmres", "pc_type": "fieldsplit", "pc_fieldsplit_type": "schur",
            "pc_fieldsplit_schur_fact_type": "full", "pc_fieldsplit_schur_precondition": "selfp",
            **_block("u", u), **_block("p", p), **extra}


def _solver_lu(**change: object) -> dict[str, object]:
    """The solver's own direct solve (spine_fenicsx.solver.DEFAULT_PETSC_OPTIONS: MUMPS LU with
    its ICNTL options) with ``change`` applied."""
    from spine_fenicsx.solver import direct_solve_options

    return {**direct_solve_options(), **change}


#: Preconditioners tried (PETSc options under the prefix ``lin_``). "lu" is the baseline.
CONFIGS: dict[str, dict[str, object]] = {
    "lu (MUMPS, baseline)": {"ksp_type": "preonly", "pc_type": "lu",
                             "pc_factor_mat_solver_type": "mumps"},
    "gmres + gamg (monolithic)": {"ksp_type": "gmres", "pc_type": "gamg"},
    "fgmres + schur(u: gamg, S: selfp jacobi)": _schur("gamg", "jacobi"),
    "fgmres + schur(u: gamg, S: selfp gamg)": _schur("gamg", "gamg"),
    "fgmres + schur(u: lu, S: selfp gamg)": _schur("lu", "gamg"),
    "fgmres + schur(u: lu, S: selfp lu)": _schur("lu", "lu"),
    "fgmres + schur(u: gamg, S: selfp lu)": _schur("gamg", "lu"),
    "fgmres + schur(u: deflation(vertebra modes) + gamg, S: selfp lu)": _schur("gamg", "lu"),
    "fgmres + schur(u: gamg tuned, S: selfp lu)": _schur(
        "gamg", "lu", fieldsplit_u_pc_gamg_threshold=0.05, fieldsplit_u_pc_gamg_agg_nsmooths=1,
        fieldsplit_u_mg_levels_ksp_type="chebyshev", fieldsplit_u_mg_levels_ksp_max_it=4,
        fieldsplit_u_mg_levels_pc_type="sor"),
    # MUMPS variants (2026-12-23): the solver's own options, then one change each. Threshold
    # pivoting (CNTL(1), default 0.01) delays pivots and grows the factors; null-pivot detection
    # (ICNTL(24)) and the scaling (ICNTL(8)) cost time in every numeric factorisation.
    "lu (MUMPS, the solver's options)": _solver_lu(),
    "lu (MUMPS, no null-pivot detection)": _solver_lu(mat_mumps_icntl_24=0),
    "lu (MUMPS, cntl_1 = 0: static pivot order)": _solver_lu(mat_mumps_cntl_1=0.0),
    "lu (MUMPS, cntl_1 = 1e-4)": _solver_lu(mat_mumps_cntl_1=1e-4),
    "lu (MUMPS, no scaling)": _solver_lu(mat_mumps_icntl_8=0),
    "lu (MUMPS, no ScaLAPACK root)": _solver_lu(mat_mumps_icntl_13=1),
    "lu (SuperLU_dist)": {
        "ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "superlu_dist"},
    # MUMPS's symmetric indefinite LDL^T of the upper triangle (the Jacobian is symmetric but
    # for the permeability's dependence on the deformation): alone, and as GMRES's preconditioner.
    "cholesky (MUMPS LDL^T of the upper triangle)": {
        "ksp_type": "preonly", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"},
    "gmres + cholesky (MUMPS LDL^T)": {
        "ksp_type": "gmres", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"},
    # Domain decomposition by tissue (2026-12-18): each vertebra's bone nodes (body, endplates,
    # posterior elements; the nodes of its bony interfaces included) one block, everything else
    # (discs, cartilage, pressure) one block, each factorised by MUMPS; around them a coarse solve
    # on the six rigid modes of L3, L4 and L5 (coarse, blocks, coarse). "gs": the blocks one after
    # the other (block Gauss-Seidel); "jacobi": all at once.
    "fgmres + coarse(vertebra modes) + tissue blocks gs (LU)": {
        "ksp_type": "fgmres", "pc_type": "composite", "blocks": "multiplicative"},
    "fgmres + coarse(vertebra modes) + tissue blocks jacobi (LU)": {
        "ksp_type": "fgmres", "pc_type": "composite", "blocks": "additive"},
    "fgmres + tissue blocks gs (LU), no coarse space": {
        "ksp_type": "fgmres", "pc_type": "fieldsplit", "blocks": "multiplicative"},
    # the same blocks as overlapping Schwarz subdomains (restricted additive Schwarz, PCASM; the
    # blocks of each rank's owned rows grown by `overlap` layers of the matrix graph)
    "fgmres + coarse(vertebra modes) + tissue blocks RAS overlap 1 (LU)": {
        "ksp_type": "fgmres", "pc_type": "composite", "blocks": "asm", "overlap": 1},
    "fgmres + coarse(vertebra modes) + tissue blocks RAS overlap 3 (LU)": {
        "ksp_type": "fgmres", "pc_type": "composite", "blocks": "asm", "overlap": 3},
    # Two levels around the rigid-vertebra system (2026-12-24): the coarse space is the range of
    # the predictor's prolongation T (all soft-tissue dofs free, the bone of L3-L5 rigid, S1's
    # fixed), solved exactly by MUMPS on T^T A T (a third of the dofs); the smoother is the block of
    # the bone nodes (L3-S1, the nodes of their bony interfaces included), optionally grown by
    # `overlap` layers of the matrix graph into the soft tissue; applied coarse, bone, coarse.
    "fgmres + two-level(rigid-vertebra system LU; bone block LU)": {
        "ksp_type": "fgmres", "pc_type": "python", "twolevel": "lu", "overlap": 0},
    "fgmres + two-level(rigid-vertebra system LU; bone block + 1 layer LU)": {
        "ksp_type": "fgmres", "pc_type": "python", "twolevel": "lu", "overlap": 1},
    "fgmres + two-level(rigid-vertebra system LU; bone block CG + GAMG to 1e-2)": {
        "ksp_type": "fgmres", "pc_type": "python", "twolevel": "gamg-cg", "overlap": 0},
    # p-multigrid (2026-12-25): two levels, the coarse space P1 displacements with the P1
    # pressure kept whole (the prolongation interpolates P1 into P2, zero on the Dirichlet
    # rows), its Galerkin operator Pᵀ A P (line elements, couplings and contact included)
    # factorised by MUMPS; on the fine level a smoother before and after (PCMG, V-cycle).
    "fgmres + p-multigrid(P1 Galerkin LU; 3 SOR sweeps)": {
        "ksp_type": "fgmres", "pc_type": "mg", "pmg": True,
        "mg_levels_ksp_type": "richardson", "mg_levels_ksp_max_it": 3,
        "mg_levels_pc_type": "sor"},
    "fgmres + p-multigrid(P1 Galerkin LU; 5 GMRES its + point-block Jacobi)": {
        "ksp_type": "fgmres", "pc_type": "mg", "pmg": True,
        "mg_levels_ksp_type": "gmres", "mg_levels_ksp_max_it": 5,
        "mg_levels_pc_type": "pbjacobi"},
    "fgmres + p-multigrid(P1 Galerkin LU; 5 GMRES its + ILU(0) per rank)": {
        "ksp_type": "fgmres", "pc_type": "mg", "pmg": True,
        "mg_levels_ksp_type": "gmres", "mg_levels_ksp_max_it": 5,
        "mg_levels_pc_type": "bjacobi", "mg_levels_sub_pc_type": "ilu"},
    "fgmres + p-multigrid(P1 Galerkin LU; each rank's block by LU)": {
        "ksp_type": "fgmres", "pc_type": "mg", "pmg": True,
        "mg_levels_ksp_type": "richardson", "mg_levels_ksp_max_it": 1,
        "mg_levels_pc_type": "bjacobi", "mg_levels_sub_pc_type": "lu"},
}
KRYLOV = {"ksp_rtol": 1e-8, "ksp_atol": 0.0, "ksp_max_it": 400, "ksp_gmres_restart": 200}


def field_is(W, i: int, comm):
    """Sorted global indices of the owned dofs of sub-space ``i`` of W (an IS), and the
    coordinates, component and collapsed-space dof of each."""
    from petsc4py import PETSc

    V, dofs = W.sub(i).collapse()
    dofs = np.asarray(dofs, dtype=np.int64).reshape(-1)
    im, bs = W.dofmap.index_map, W.dofmap.index_map_bs
    owned = np.flatnonzero(dofs < im.size_local * bs)
    wd = dofs[owned]
    glob = im.local_to_global((wd // bs).astype(np.int32)) * bs + wd % bs
    order = np.argsort(glob)
    vbs = V.dofmap.index_map_bs
    X = V.tabulate_dof_coordinates()[owned // vbs][order]
    comp = (owned % vbs)[order]
    is_ = PETSc.IS().createGeneral(glob[order].astype(PETSc.IntType), comm=comm)
    return is_, X, comp, owned[order]  # the last: V's unrolled dof of each


def rigid_modes(X: np.ndarray, comp: np.ndarray, comm):
    """The six rigid-body modes on displacement dofs (coordinates X, component comp)."""
    from petsc4py import PETSc

    n = len(comp)
    c = X.mean(axis=0) if n else np.zeros(3)
    c = np.array(comm.allreduce(c * n)) / max(comm.allreduce(n), 1)
    Y = X - c
    vecs = []
    for k in range(3):  # translations
        v = PETSc.Vec().createMPI((n, PETSc.DECIDE), comm=comm)
        v.setArray((comp == k).astype(float))
        vecs.append(v)
    # rotations about x, y, z: u = e_k x y
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        r = np.cross(e[None, :], Y)
        v = PETSc.Vec().createMPI((n, PETSc.DECIDE), comm=comm)
        v.setArray(r[np.arange(n), comp])
        vecs.append(v)
    # GAMG wants an orthonormal basis
    for i, v in enumerate(vecs):
        for w in vecs[:i]:
            v.axpy(-v.dot(w), w)
        v.normalize()
    return PETSc.NullSpace().create(vectors=vecs, comm=comm)


def vertebra_modes(sp, V, vdofs: np.ndarray, X: np.ndarray, comp: np.ndarray, comm):
    """Deflation space of the u block: the six rigid modes of each of L3, L4, L5, each nonzero on
    that vertebra's nodes only (columns of an array, rows in the u block's order)."""
    import dolfinx.fem

    from spine_fenicsx.geometry.params import VERTEBRAE

    vbs = V.dofmap.index_map_bs
    cols = []
    for v in VERTEBRAE:
        names = [n for n in sp.sm.tags if n.startswith(v + "_") and sp.sm.tags[n][0] == 3]
        cells = np.concatenate([sp.sm.cell_tags.find(sp.sm.cell_tag(n)) for n in names])
        blocks = dolfinx.fem.locate_dofs_topological(V, 3, cells)
        on = np.zeros(V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts, bool)
        on[blocks] = True
        mask = on[vdofs // vbs].astype(float)
        n_on = comm.allreduce(int(mask.sum()))
        c = comm.allreduce((X * mask[:, None]).sum(axis=0)) / max(n_on / 1.0, 1.0)
        Y = X - c
        for k in range(3):
            cols.append(mask * (comp == k))
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1.0
            cols.append(mask * np.cross(e[None, :], Y)[np.arange(len(comp)), comp])
    return np.column_stack(cols)


def coarse_operator(A, Z: np.ndarray, comm) -> np.ndarray:
    """Zᵀ A Z (replicated on every rank) for the columns of Z (rows: this rank's owned rows)."""
    x = A.createVecRight()
    y = A.createVecLeft()
    AZ = np.empty_like(Z)
    for j in range(Z.shape[1]):
        x.setArray(Z[:, j])
        A.mult(x, y)
        AZ[:, j] = y.getArray()
    x.destroy()
    y.destroy()
    return np.array(comm.allreduce(Z.T @ AZ))


class TwoLevel:
    """Two-level preconditioner of the u block: GAMG plus a coarse solve on the vertebrae's rigid
    modes Z, applied multiplicatively (coarse, GAMG on the rest, coarse again)."""

    def __init__(self, A, Z: np.ndarray, comm) -> None:
        from petsc4py import PETSc

        self.A, self.Z, self.comm = A, Z, comm
        self.gamg = PETSc.PC().create(comm)
        self.gamg.setOperators(A)
        self.gamg.setType("gamg")
        self.gamg.setUp()
        self.E = coarse_operator(A, Z, comm)
        self.t, self.r = A.createVecRight(), A.createVecLeft()

    def _coarse(self, r: np.ndarray) -> np.ndarray:
        return self.Z @ np.linalg.solve(self.E, np.array(self.comm.allreduce(self.Z.T @ r)))

    def setUp(self, pc) -> None:  # noqa: N802, D102
        pass

    def apply(self, pc, b, x) -> None:  # noqa: D102
        try:
            self._apply(b, x)
        except Exception:  # a Python error inside a PC is only "error code 101" otherwise
            import traceback

            traceback.print_exc()
            raise

    def _apply(self, b, x) -> None:
        y = self._coarse(b.getArray(readonly=True))
        self.t.setArray(y)
        self.A.mult(self.t, self.r)
        res = b.duplicate()
        b.copy(res)
        res.axpy(-1.0, self.r)
        self.gamg.apply(res, x)
        x.axpy(1.0, self.t)
        self.A.mult(x, self.r)
        b.copy(res)
        res.axpy(-1.0, self.r)
        x.setArray(x.getArray(readonly=True) + self._coarse(res.getArray(readonly=True)))
        res.destroy()


class Coarse:
    """A Python PC: the Galerkin coarse solve x = Z (Zᵀ A Z)⁻¹ Zᵀ b on the columns of Z."""

    def __init__(self, A, Z: np.ndarray, comm) -> None:
        self.Z, self.comm = Z, comm
        self.E = coarse_operator(A, Z, comm)

    def setUp(self, pc) -> None:  # noqa: N802, D102
        pass

    def apply(self, pc, b, x) -> None:  # noqa: D102
        r = np.array(self.comm.allreduce(self.Z.T @ b.getArray(readonly=True)))
        x.setArray(self.Z @ np.linalg.solve(self.E, r))


class RigidTwoLevel:
    """A Python PC: two levels around the rigid-vertebra system (the predictor's reduction).

    Coarse: x += T (Tᵀ A T)⁻¹ Tᵀ r, with T the prolongation of
    :class:`spine_fenicsx.rigid.RigidBodyReduction` at the current state (every soft-tissue dof
    free, each lumbar vertebra's bone one rigid body, the sacrum's bone held), factorised by
    MUMPS. Smoother: the block of the bone rows (the rows T does not keep), grown by ``overlap``
    layers of the matrix graph, solved by MUMPS (``bone = "lu"``) or by CG with GAMG to a
    relative 1e-2 (``"gamg-cg"``; near-nullspace: the six rigid modes of the bone nodes).
    Applied multiplicatively: coarse, smoother, coarse. ``inner``: the smoother's Krylov
    iterations per application.
    """

    def __init__(self, A, sp, bone: str, overlap: int, comm) -> None:
        from petsc4py import PETSc

        prob = sp.model.problem
        pr = prob.predictor
        if pr is None:
            raise SystemExit("two-level: the run has no rigid-vertebra predictor "
                             "([solver] predictor = \"rigid\")")
        b = prob.residual_vector()
        pr.reduce_matrix(prob.x, A, b)  # T at this state
        self.A, self.T, self.comm = A, pr.T, comm
        self.Ac = A.ptap(self.T)  # Galerkin (without the rotations' geometric term)
        self.kc = self._lu(self.Ac, "tl_c_")
        lo, hi = A.getOwnershipRange()
        slaved = np.ones(hi - lo, dtype=bool)
        slaved[pr.keep] = False
        rows = np.flatnonzero(slaved)
        rows = np.concatenate([rows, self._layers(A, rows, overlap, comm)])
        self.is_b = PETSc.IS().createGeneral((lo + rows).astype(PETSc.IntType), comm=comm)
        self.Ab = A.createSubMatrix(self.is_b, self.is_b)
        if bone == "lu":
            self.kb = self._lu(self.Ab, "tl_b_")
        else:
            self.kb = PETSc.KSP().create(comm)
            self.kb.setOptionsPrefix("tl_b_")
            self.kb.setOperators(self.Ab)
            self.kb.setType("cg")
            self.kb.setTolerances(rtol=1e-2, atol=0.0, max_it=200)
            self.kb.getPC().setType("gamg")
            # every bone row is a displacement row: rigid modes from their coordinates
            coords = np.zeros((hi - lo, 3))
            comp = np.full(hi - lo, -1)
            nodes = sp.nodes  # this rank's own displacement nodes
            for k in range(3):
                coords[nodes.glob[:, k] - lo] = nodes.coords
                comp[nodes.glob[:, k] - lo] = k
            if (comp[rows] < 0).any():
                raise SystemExit("two-level: a bone row is not a displacement row")
            self.Ab.setNearNullSpace(rigid_modes(coords[rows], comp[rows], comm))
            self.kb.setFromOptions()
        self.kb.setUp()
        self.inner: list[int] = []
        self.rc, self.xc = self.T.createVecRight(), self.T.createVecRight()
        self.r = A.createVecLeft()
        self.rb, self.xb = self.Ab.createVecLeft(), self.Ab.createVecRight()
        self.size = comm.allreduce(len(rows))

    @staticmethod
    def _lu(M, prefix: str):
        from petsc4py import PETSc

        from spine_fenicsx.solver import direct_solve_options

        opts = PETSc.Options()
        for k, v in direct_solve_options().items():
            opts[prefix + k] = v
        ksp = PETSc.KSP().create(M.getComm())
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(M)
        ksp.setFromOptions()
        ksp.setUp()
        for k in direct_solve_options():  # not left for the next configuration's blocks
            opts.delValue(prefix + k)
        return ksp

    @staticmethod
    def _layers(A, rows: np.ndarray, n: int, comm) -> np.ndarray:
        """Owned rows within ``n`` layers of the matrix graph of ``rows`` (not in them)."""
        lo, hi = A.getOwnershipRange()
        N = A.getSize()[0]
        mask = np.zeros(N, dtype=bool)
        for part in comm.allgather(lo + rows):
            mask[part] = True
        first = mask[lo:hi].copy()
        ia, ja, _ = A.getValuesCSR()
        for _ in range(n):
            hit = np.add.reduceat(mask[ja].astype(np.int64), ia[:-1]) > 0
            new = np.flatnonzero(hit & ~mask[lo:hi])
            for part in comm.allgather(lo + new):
                mask[part] = True
        return np.flatnonzero(mask[lo:hi] & ~first)

    def _coarse(self, r, x) -> None:
        self.T.multTranspose(r, self.rc)
        self.kc.solve(self.rc, self.xc)
        self.T.multAdd(self.xc, x, x)

    def _bone(self, r, x) -> None:
        sub = r.getSubVector(self.is_b)
        sub.copy(self.rb)
        r.restoreSubVector(self.is_b, sub)
        self.kb.solve(self.rb, self.xb)
        self.inner.append(self.kb.getIterationNumber())
        sub = x.getSubVector(self.is_b)
        sub.axpy(1.0, self.xb)
        x.restoreSubVector(self.is_b, sub)

    def setUp(self, pc) -> None:  # noqa: N802, D102
        pass

    def apply(self, pc, b, x) -> None:  # noqa: D102
        x.set(0.0)
        for i, step in enumerate((self._coarse, self._bone, self._coarse)):
            if i:
                self.A.mult(x, self.r)
                self.r.aypx(-1.0, b)
            step(b if i == 0 else self.r, x)

    def free(self) -> None:
        """Free the PETSc objects (collective; not ``destroy``, which PCPYTHON calls)."""
        for obj in (self.kc, self.kb, self.Ac, self.Ab, self.is_b, self.rc, self.xc, self.r,
                    self.rb, self.xb):
            obj.destroy()


def tissue_blocks(sp, lo: int, hi: int, comm):
    """Index sets of the tissue blocks: per vertebra (L3, L4, L5, S1) the global dofs of the
    nodes of its bone cells, then all other dofs (soft tissue and pressure); and the rigid modes
    of L3, L4, L5 on their bone nodes (columns; rows: this rank's owned rows)."""
    from petsc4py import PETSc

    from spine_fenicsx.geometry.params import VERTEBRAE
    from spine_fenicsx.simulations.spine.model import _body

    nodes = sp.nodes
    taken = np.zeros(hi - lo, dtype=bool)
    blocks, cols = [], []
    for v in (*VERTEBRAE, "S1"):
        regions = ["S1_bone"] if v == "S1" else [*_body(v), f"{v}_posterior"]
        rows = sp._owned_rows(regions)
        rows = rows[~taken[nodes.glob[rows, 0] - lo]]  # a node on two bones goes to the first
        g = nodes.glob[rows]
        taken[(g - lo).ravel()] = True
        blocks.append((v, np.sort(g.ravel())))
        if v == "S1":
            continue
        X = nodes.coords[rows]
        n = comm.allreduce(len(X))
        c = comm.allreduce(X.sum(axis=0)) / max(n, 1)
        for k in range(3):
            col = np.zeros(hi - lo)
            col[g[:, k] - lo] = 1.0
            cols.append(col)
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1.0
            r = np.cross(e[None, :], X - c)  # (n, 3)
            col = np.zeros(hi - lo)
            col[(g - lo).ravel()] = r.ravel()
            cols.append(col)
    blocks.append(("soft", lo + np.flatnonzero(~taken)))
    ises = [(name, PETSc.IS().createGeneral(idx.astype(PETSc.IntType), comm=comm))
            for name, idx in blocks]
    return ises, np.column_stack(cols)


def setup_tissue_blocks(pc, A, sp, kind: str, coarse: bool, comm, overlap: int = 0) -> None:
    """Make ``pc`` the tissue-block preconditioner (with the coarse space around it if
    ``coarse``); every block is factorised by MUMPS."""
    from petsc4py import PETSc

    lo, hi = A.getOwnershipRange()
    ises, Z = tissue_blocks(sp, lo, hi, comm)
    opts = PETSc.Options()
    if coarse:
        pc.setType("composite")
        pc.setCompositeType(PETSc.PC.CompositeType.MULTIPLICATIVE)
        for t in ("python", "asm" if kind == "asm" else "fieldsplit", "python"):
            pc.addCompositePCType(t)
        pc.setOperators(A)
        ctx = Coarse(A, Z, comm)
        for i in (0, 2):
            sub = pc.getCompositePC(i)
            sub.setOperators(A)
            sub.setPythonContext(ctx)
        fs = pc.getCompositePC(1)
        fs.setOperators(A)
    else:
        fs = pc
        fs.setType("fieldsplit")
    if kind == "asm":
        prefix = fs.getOptionsPrefix() or ""
        fs.setASMLocalSubdomains(len(ises), [i for _, i in ises])
        fs.setASMOverlap(overlap)
        opts[f"{prefix}sub_ksp_type"] = "preonly"
        opts[f"{prefix}sub_pc_type"] = "lu"
        opts[f"{prefix}sub_pc_factor_mat_solver_type"] = "mumps"
        fs.setFromOptions()
        if comm.rank == 0:
            print(f"# tissue subdomains per rank: {len(ises)}, overlap {overlap}", flush=True)
        return
    fs.setFieldSplitIS(*ises)
    fs.setFieldSplitType(PETSc.PC.CompositeType.MULTIPLICATIVE if kind == "multiplicative"
                         else PETSc.PC.CompositeType.ADDITIVE)
    prefix = fs.getOptionsPrefix() or ""
    for name, _ in ises:
        opts[f"{prefix}fieldsplit_{name}_ksp_type"] = "preonly"
        opts[f"{prefix}fieldsplit_{name}_pc_type"] = "lu"
        opts[f"{prefix}fieldsplit_{name}_pc_factor_mat_solver_type"] = "mumps"
    fs.setFromOptions()
    if comm.rank == 0:
        sizes = ", ".join(f"{n} {i.getSize()}" for n, i in ises)
        print(f"# tissue blocks: {sizes}; coarse space {Z.shape[1] if coarse else 0}", flush=True)


def p1_prolongation(W, bc_rows: np.ndarray, comm):
    """The prolongation of the p-multigrid: coarse space P1 displacements and the P1 pressure
    of W = P2³ × P1 (a Mat, rows W's owned dofs, columns the coarse dofs, each rank owning its
    P1 displacement dofs then its pressure dofs). Displacement rows interpolate P1 into P2;
    pressure rows are the identity; the rows of the Dirichlet dofs (global ``bc_rows``) are zero,
    so that the coarse space satisfies the homogeneous conditions of a Newton update."""
    import dolfinx.fem
    import dolfinx.fem.petsc
    from petsc4py import PETSc

    Vu, to_w_u = W.sub(0).collapse()
    Vp, to_w_p = W.sub(1).collapse()
    to_w_u = np.asarray(to_w_u).reshape(-1)
    to_w_p = np.asarray(to_w_p).reshape(-1)
    V1 = dolfinx.fem.functionspace(W.mesh, ("Lagrange", 1, (3,)))
    interp = dolfinx.fem.petsc.interpolation_matrix(V1, Vu)
    interp.assemble()
    n1 = V1.dofmap.index_map.size_local * 3
    npr = Vp.dofmap.index_map.size_local
    sizes = np.array(comm.allgather((n1, npr)))  # per rank
    start = np.concatenate([[0], np.cumsum(sizes.sum(axis=1))])
    r1 = np.concatenate([[0], np.cumsum(sizes[:, 0])])  # V1's global (unrolled) ranges
    rp = np.concatenate([[0], np.cumsum(sizes[:, 1])])

    def coarse(g: np.ndarray, ranges: np.ndarray, shift: np.ndarray) -> np.ndarray:
        s = np.searchsorted(ranges, g, side="right") - 1
        return start[s] + shift[s] + (g - ranges[s])

    n_w = W.dofmap.index_map.size_local  # a mixed space: block size 1
    bc = np.zeros(n_w, dtype=bool)
    bc[np.asarray(bc_rows, dtype=np.int64) - W.dofmap.index_map.local_range[0]] = True
    ia, ja, a = interp.getValuesCSR()
    ja = coarse(ja, r1, np.zeros(len(r1) - 1, dtype=np.int64))
    n_u = Vu.dofmap.index_map.size_local * 3
    counts = np.zeros(n_w, dtype=np.int64)
    cols: list = [np.zeros(0, dtype=np.int64)] * n_w
    vals: list = [np.zeros(0)] * n_w
    for i in range(n_u):  # owned collapsed dofs are owned W dofs
        w = to_w_u[i]
        if not bc[w]:
            c, v = ja[ia[i]:ia[i + 1]], a[ia[i]:ia[i + 1]]
            keep = np.abs(v) > 1e-14
            cols[w], vals[w], counts[w] = c[keep], v[keep], keep.sum()
    pc = coarse(Vp.dofmap.index_map.local_range[0] + np.arange(npr), rp, sizes[:, 0])
    for j in range(npr):
        w = to_w_p[j]
        if not bc[w]:
            cols[w], vals[w], counts[w] = pc[j:j + 1], np.ones(1), 1
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(PETSc.IntType)
    P = PETSc.Mat().createAIJ(
        ((n_w, PETSc.DECIDE), (n1 + npr, PETSc.DECIDE)),
        csr=(indptr, np.concatenate(cols).astype(PETSc.IntType), np.concatenate(vals)),
        comm=comm)
    P.assemble()
    interp.destroy()
    return P


def setup_pmg(ksp, A, P, comm):
    """Two-level PCMG on ``ksp``: interpolation P, coarse operator Pᵀ A P (its empty rows, the
    coarse dofs every fine row of which is a Dirichlet row, get a unit diagonal) solved by MUMPS,
    the smoother of the options on A. Returns the coarse matrix (to destroy)."""
    from petsc4py import PETSc

    from spine_fenicsx.solver import direct_solve_options

    pc = ksp.getPC()
    pc.setType("mg")
    pc.setMGLevels(2)
    pc.setMGInterpolation(1, P)
    Ac = A.ptap(P)
    lo = Ac.getOwnershipRange()[0]
    empty = np.flatnonzero(Ac.getDiagonal().getArray() == 0.0)
    Ac.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
    for i in empty:
        Ac.setValue(lo + int(i), lo + int(i), 1.0)
    Ac.assemble()
    coarse = pc.getMGCoarseSolve()
    coarse.setOperators(Ac)
    coarse.setType("preonly")
    opts = PETSc.Options()
    prefix = coarse.getOptionsPrefix() or ""
    for k, v in direct_solve_options().items():
        if k.startswith(("pc_", "mat_mumps")):
            opts[prefix + k] = v
    coarse.getPC().setType("lu")
    coarse.setFromOptions()
    pc.getMGSmoother(1).setOperators(A)
    n_empty = comm.allreduce(len(empty))  # collective: outside the rank-0 branch
    if comm.rank == 0:
        print(f"# p-multigrid: coarse {Ac.getSize()[0]} dofs "
              f"({n_empty} empty rows given a unit diagonal)", flush=True)
    return Ac


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sim", default="standing", help="spine simulation (its first step)")
    ap.add_argument("--case", default="extension", help="rom load case")
    ap.add_argument("--level", default="coarse")
    ap.add_argument("--only", nargs="*", default=None, help="configuration names to run")
    args = ap.parse_args()

    from mpi4py import MPI

    import spine_fenicsx  # noqa: F401
    from spine_fenicsx.simulations.spine import SpineSimulation, load_config

    comm = MPI.COMM_WORLD
    from petsc4py import PETSc

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_solver import machine  # the CPU line of every benchmark

    ov: dict = {"mesh": {"level": args.level}, "output": {"xdmf": False, "plots": False,
                                                          "render": False}}
    if args.sim == "rom":
        ov["protocol"] = {"moment_case": args.case}
    cfg = load_config(args.sim, None, ov)
    sim = SpineSimulation(cfg, comm)
    sp = sim.spine
    dt = cfg.time.dt_initial
    sp.set_time(dt, dt)
    prob = sp.model.problem
    A = prob.jacobian_matrix()
    b = prob.residual_vector().copy()
    W = sp.model.W
    is_u, X, comp, vdofs_u = field_is(W, 0, comm)
    is_p = field_is(W, 1, comm)[0]
    is_u.compose("nearnullspace", rigid_modes(X, comp, comm))
    names = [n for n in CONFIGS if not args.only or any(o in n for o in args.only)]
    deflation = (vertebra_modes(sp, W.sub(0).collapse()[0], vdofs_u, X, comp, comm)
                 if any("deflation" in n for n in names) else None)
    n = A.getSize()[0]
    At = A.transpose(PETSc.Mat())  # how far from symmetric is the Jacobian?
    At.axpy(-1.0, A)
    asym = At.norm(PETSc.NormType.FROBENIUS) / A.norm(PETSc.NormType.FROBENIUS)
    At.destroy()
    if comm.rank == 0:
        print(f"# |A - A^T|_F / |A|_F = {asym:.2e}", flush=True)
        print(f"# {machine()}; {comm.size} rank(s); {args.sim} level {args.level}: {n} dofs "
              f"(u {is_u.getSize()}, p {is_p.getSize()}); Jacobian of the first update of "
              f"step 1 (t = {dt:g} s); target |r|/|b| = {KRYLOV['ksp_rtol']:g}", flush=True)
        print("| preconditioner | its | reason | true rel. residual | setup (s) | solve (s) | "
              "total / LU | numeric refactorisation (s) |", flush=True)
        print("|---|---|---|---|---|---|---|---|", flush=True)
    base = None
    prolongation = None  # of the p-multigrid, made once
    opts = PETSc.Options()
    for name in names:
        conf = CONFIGS[name]
        prefix = "lin_"
        for k in list(opts.getAll()):
            if k.startswith(prefix):
                opts.delValue(k)
        for k, v in {**(KRYLOV if conf["ksp_type"] != "preonly" else {}), **conf}.items():
            if k not in ("blocks", "overlap", "twolevel", "pmg"):
                opts[prefix + k] = v
        ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(A)
        if conf["pc_type"] == "fieldsplit" and "blocks" not in conf:
            ksp.getPC().setType("fieldsplit")
            ksp.getPC().setFieldSplitIS(("u", is_u), ("p", is_p))
        ksp.setFromOptions()
        Ac = None
        if conf.get("pmg") and prolongation is None:  # once per mesh, outside the timing
            prolongation = p1_prolongation(W, prob._bc_dofs, comm)
        if "blocks" in conf:
            setup_tissue_blocks(ksp.getPC(), A, sp, str(conf["blocks"]),
                                conf["pc_type"] == "composite", comm,
                                int(conf.get("overlap", 0)))
        x = A.createVecRight()
        comm.Barrier()
        t0 = time.perf_counter()
        two = None
        try:
            if conf.get("pmg"):  # the Galerkin product is part of the setup
                Ac = setup_pmg(ksp, A, prolongation, comm)
            if "twolevel" in conf:
                two = RigidTwoLevel(A, sp, str(conf["twolevel"]), int(conf["overlap"]), comm)
                ksp.getPC().setPythonContext(two)
            ksp.setUp()
            if "deflation" in name:  # the u block: vertebra coarse space around GAMG
                sub = ksp.getPC().getFieldSplitSubKSP()[0]
                Auu = sub.getOperators()[0]
                sub.getPC().setType("python")
                sub.getPC().setPythonContext(TwoLevel(Auu, deflation, comm))
                sub.setUp()
            t1 = time.perf_counter()
            ksp.solve(b, x)
            t2 = time.perf_counter()
            if conf["pc_type"] == "fieldsplit" and "blocks" not in conf:  # u block: rigid modes?
                Auu = ksp.getPC().getFieldSplitSubKSP()[0].getOperators()[0]
                if Auu.getNearNullSpace().handle == 0 and comm.rank == 0:
                    print(f"# {name}: the u block has no near-nullspace", flush=True)
            its, reason = ksp.getIterationNumber(), int(ksp.getConvergedReason())
            r = b.duplicate()
            A.mult(x, r)
            r.aypx(-1.0, b)
            rel = r.norm() / b.norm()
            r.destroy()
        except PETSc.Error as e:
            if comm.rank == 0:
                print(f"# {name}: PETSc error {e}", flush=True)
            t1 = t2 = time.perf_counter()
            its, reason, rel = -1, int(getattr(e, "ierr", -1)), float("nan")
        total = t2 - t0
        if base is None:
            base = total
        refac = "–"
        if conf["pc_type"] in ("lu", "cholesky") and its >= 0:
            # new values, same pattern (what a Newton loop does): the numeric factorisation only
            A.scale(1.0 + 1e-12)
            ksp.setOperators(A)
            comm.Barrier()
            t3 = time.perf_counter()
            ksp.setUp()
            refac = f"{time.perf_counter() - t3:.2f}"
            if conf.get("pc_factor_mat_solver_type") == "mumps":
                F = ksp.getPC().getFactorMatrix()
                # RINFOG(3): flops of the elimination; INFOG(9): entries of the factors;
                # INFOG(12): off-diagonal (2x2 or delayed) pivots
                refac += (f" ({F.getMumpsRinfog(3):.2e} flops, {F.getMumpsInfog(9):.2e} "
                          f"entries, {F.getMumpsInfog(12)} off-diag. pivots)")
        if two is not None:
            inner = comm.allreduce(sum(two.inner)) / max(comm.size * len(two.inner), 1)
            refac = (f"(smoother block {two.size} dofs, coarse {two.Ac.getSize()[0]}; "
                     f"{inner:.1f} inner its per application)")
        if comm.rank == 0:
            print(f"| {name} | {its} | {reason} | {rel:.1e} | {t1 - t0:.2f} | {t2 - t1:.2f} | "
                  f"{total / base:.2f} | {refac} |", flush=True)
        ksp.destroy()
        if two is not None:
            two.free()
        if Ac is not None:
            Ac.destroy()
        x.destroy()
    sp.model.release()


if __name__ == "__main__":
    main()
