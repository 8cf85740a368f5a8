"""Rigid vertebrae: the Newton system of the spine restricted to six dofs per vertebra.

The reduced model of ``[materials] bone = "rigid"`` (docs/model.md §6.4). Bone is about 10⁴ times
stiffer than the disc and holds about two thirds of the displacement dofs of the spine mesh. Here
every displacement node of a vertebra's bone cells (body, bony endplates, posterior elements)
follows one rigid motion of that vertebra: a translation t and a rotation about the current
centroid c of those nodes. The sacrum's bone nodes are fixed. The discs, the cartilage endplates
and the facet cartilage stay deformable, and their nodes on a bony interface move with the bone.
The bone cells then carry no strain and drop out of the forms; the line elements, couplings,
loads and contacts still act on bone nodes, and reach the rigid dofs through the reduction.

With T the prolongation of the reduced unknowns (the free soft-tissue dofs and 6 per vertebra) to
the full ones, and F the full residual, each update solves

    (Tᵀ J T + G) dq = Tᵀ F,

where G is the geometric term of the rotations: the derivative of the moment Σ r × F about the
centroid as the body turns, G = Σ_n (r_n F_nᵀ − (r_n · F_n) I) on each vertebra's rotation block.
It makes the reduced Jacobian the exact derivative of the reduced residual, so Newton keeps its
quadratic rate. The update of a vertebra is applied as the exact rotation R(ω) (not ω ×): its
nodes stay exactly rigid, and the finite-rotation correction of the soft tissue next to it
(:class:`spine_fenicsx.solver.RigidRotationCorrection`) uses the same ω.

Every method is collective.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from spine_fenicsx import _compat  # noqa: F401

# isort: split

from petsc4py import PETSc  # noqa: E402

from spine_fenicsx.kinematics import rotation_matrix  # noqa: E402
from spine_fenicsx.solver import RigidRotationCorrection  # noqa: E402

#: Column offsets inside a body's 6 reduced dofs: translation (0, 1, 2), rotation (3, 4, 5).
_ROT = 3


class RigidBodyReduction:
    """Restrict the Newton system to the soft-tissue dofs plus 6 rigid dofs per free body.

    Args:
        comm: the mesh communicator.
        x: a vector of the full system (its layout: owned rows, global numbering).
        bodies: per free body, the owned W-local dof indices (n, 3) of its rigid nodes and their
            reference coordinates (n, 3).
        fixed: owned W-local dof indices of the nodes of fixed bodies (held at their value).
        correction: the finite-rotation correction of the soft tissue (groups: the free bodies
            in the order of ``bodies``; the bodies' own nodes are dropped from them, since
            :meth:`prolong` turns those exactly); applied with this reduction's rotations.
    """

    def __init__(self, comm: Any, x: PETSc.Vec,
                 bodies: Sequence[tuple[np.ndarray, np.ndarray]], fixed: np.ndarray,
                 correction: RigidRotationCorrection | None = None) -> None:
        self.comm = comm
        self.bodies = [(np.asarray(i, dtype=np.int64).reshape(-1, 3),
                        np.asarray(X, dtype=float).reshape(-1, 3)) for i, X in bodies]
        self.correction = correction
        lo, hi = x.getOwnershipRange()
        n_own = hi - lo
        slaved = np.zeros(n_own, dtype=bool)
        for idx, _ in self.bodies:
            if slaved[idx.ravel()].any():
                raise ValueError("RigidBodyReduction: a node belongs to two bodies")
            slaved[idx.ravel()] = True
        slaved[np.asarray(fixed, dtype=np.int64).ravel()] = True
        self.keep = np.flatnonzero(~slaved)
        if correction is not None:  # the bodies' own nodes get the exact rotation in prolong
            correction.groups = [(i[~slaved[i[:, 0]]], X[~slaved[i[:, 0]]])
                                 for i, X in correction.groups]
        nb = len(self.bodies)
        self.n_rigid = 6 * nb
        self.last = comm.size - 1
        n_red = len(self.keep) + (self.n_rigid if comm.rank == self.last else 0)
        start = comm.exscan(n_red) or 0
        self.n_red_global = comm.allreduce(n_red)
        self.rigid0 = self.n_red_global - self.n_rigid  # first rigid dof (owned by the last rank)
        # T in COO: keep rows (one 1 each), then per body its nodes' rows (translation 1 + two
        # rotation entries per row; zeros of e_a × r kept out)
        rows = [lo + self.keep]
        cols = [start + np.arange(len(self.keep))]
        self._body_slices = []
        n0 = len(self.keep)
        for k, (idx, _) in enumerate(self.bodies):
            base = self.rigid0 + 6 * k
            gi = lo + idx  # (n, 3) global rows
            r_rows = np.repeat(gi.reshape(-1), 3)
            r_cols = np.tile(np.array([[base + 0, base + _ROT + 1, base + _ROT + 2],
                                       [base + 1, base + _ROT + 0, base + _ROT + 2],
                                       [base + 2, base + _ROT + 0, base + _ROT + 1]]),
                             (len(idx), 1)).reshape(-1)
            rows.append(r_rows)
            cols.append(r_cols)
            self._body_slices.append(slice(n0, n0 + r_rows.size))
            n0 += r_rows.size
        coo_i = np.concatenate(rows).astype(PETSc.IntType)
        coo_j = np.concatenate(cols).astype(PETSc.IntType)
        self._coo_n = coo_i.size
        T = PETSc.Mat().create(comm)
        T.setSizes(((n_own, x.getSize()), (n_red, self.n_red_global)))
        T.setType(PETSc.Mat.Type.AIJ)
        T.setPreallocationCOO(coo_i, coo_j)
        self.T = T
        self.Ar: PETSc.Mat | None = None
        self.br = T.createVecRight()
        self.dq = T.createVecRight()
        self.centres = np.zeros((nb, 3))
        self.last_angle = 0.0

    # -- geometry of the current state -----------------------------------------------------------
    def _positions(self, xa: np.ndarray) -> list[np.ndarray]:
        """Current positions of each body's nodes, and (in ``centres``) their centroids."""
        ys = [X + xa[idx] for idx, X in self.bodies]
        s = np.array([[len(y), *y.sum(axis=0)] for y in ys]).reshape(-1, 4)
        s = self.comm.allreduce(s)
        self.centres = s[:, 1:] / np.maximum(s[:, :1], 1.0)
        return ys

    # -- the reduced system ----------------------------------------------------------------------
    def restrict(self, x: PETSc.Vec, b: PETSc.Vec) -> PETSc.Vec:
        """Tᵀ b at the state ``x``: the free rows, then force and moment about c per body."""
        xa, ba = x.getArray(readonly=True), b.getArray(readonly=True)
        ys = self._positions(xa)
        fm = np.zeros((len(self.bodies), 6))
        for k, (idx, _) in enumerate(self.bodies):
            f = ba[idx]
            fm[k, :3] = f.sum(axis=0)
            fm[k, 3:] = np.cross(ys[k] - self.centres[k], f).sum(axis=0)
        fm = self.comm.allreduce(fm)
        out = self.br.getArray()
        out[:len(self.keep)] = ba[self.keep]
        if self.comm.rank == self.last:
            out[len(self.keep):] = fm.reshape(-1)
        return self.br

    def reduce_matrix(self, x: PETSc.Vec, A: PETSc.Mat, b: PETSc.Vec) -> PETSc.Mat:
        """Tᵀ A T + G at the state ``x`` with full residual ``b`` (the matrix to factorise)."""
        xa, ba = x.getArray(readonly=True), b.getArray(readonly=True)
        ys = self._positions(xa)
        vals = np.zeros(self._coo_n)
        vals[:len(self.keep)] = 1.0
        G = np.zeros((len(self.bodies), 3, 3))
        for k, (idx, _) in enumerate(self.bodies):
            r = ys[k] - self.centres[k]
            # row a of a node: translation 1, then (e_b × r)_a for the two rotations b != a
            v = np.empty((len(r), 3, 3))
            v[:, :, 0] = 1.0
            v[:, 0, 1], v[:, 0, 2] = r[:, 2], -r[:, 1]
            v[:, 1, 1], v[:, 1, 2] = -r[:, 2], r[:, 0]
            v[:, 2, 1], v[:, 2, 2] = r[:, 1], -r[:, 0]
            vals[self._body_slices[k]] = v.reshape(-1)
            f = ba[idx]
            G[k] = r.T @ f - np.eye(3) * np.einsum("ij,ij->", r, f)
        G = self.comm.allreduce(G)
        self.T.setValuesCOO(vals, addv=PETSc.InsertMode.INSERT_VALUES)
        self.T.assemble()
        try:
            self.Ar = A.ptap(self.T, result=self.Ar)
        except PETSc.Error:  # the Jacobian's pattern changed: a new product
            if self.Ar is not None:
                self.Ar.destroy()
            self.Ar = A.ptap(self.T)
        Ar = self.Ar
        Ar.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        if self.comm.rank == self.last:
            for k in range(len(self.bodies)):
                rc = np.arange(3, dtype=PETSc.IntType) + self.rigid0 + 6 * k + _ROT
                Ar.setValues(rc, rc, G[k], addv=PETSc.InsertMode.ADD_VALUES)
        Ar.assemble()
        return Ar

    def prolong(self, x: PETSc.Vec, dq: PETSc.Vec, dx: PETSc.Vec) -> None:
        """Dx (the full update, x <- x - dx) from dq, with the exact rotation of each body."""
        xa = x.getArray(readonly=True)
        ys = self._positions(xa)
        qa = dq.getArray(readonly=True)
        rigid = np.zeros(self.n_rigid)
        if self.comm.rank == self.last:
            rigid[:] = qa[len(self.keep):]
        rigid = self.comm.bcast(rigid, root=self.last).reshape(-1, 6)
        da = dx.getArray()
        da[:] = 0.0
        da[self.keep] = qa[:len(self.keep)]
        omegas = np.zeros((len(self.bodies), 3))
        for k, (idx, _) in enumerate(self.bodies):
            t, w = rigid[k, :3], rigid[k, 3:]
            omegas[k] = -w  # the update d = -dx turns the body by R(-w) about c
            r = ys[k] - self.centres[k]
            da[idx] = t - r @ (rotation_matrix(-w) - np.eye(3)).T
        self.last_angle = float(np.max(np.linalg.norm(omegas, axis=1), initial=0.0))
        if self.correction is not None:
            self.correction.apply(x, dx, self.centres, omegas)

    def release_matrix(self) -> None:
        """Free the reduced matrix and its product data (collective).

        The next :meth:`reduce_matrix` makes them anew. The predictor calls it after each
        prediction unless ``keep_factorisations`` is set, so that its matrix does not add to the
        memory of the full factorisation.
        """
        if self.Ar is not None:
            self.Ar.destroy()
            self.Ar = None

    def destroy(self) -> None:
        """Free the PETSc objects (collective)."""
        for obj in (self.T, self.Ar, self.br, self.dq):
            if obj is not None:
                obj.destroy()
