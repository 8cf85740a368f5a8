"""Dead point forces transmitted to the solid through a coupling (a ``DiscreteContribution``).

A force F(t) (N, fixed direction in the global frame, i.e. a dead load) acts at a point whose
position is linear in the displacement dofs, x = X + Σ_k a_k u_k (a carried / rigid-fit or a
distributing coupling of :mod:`spine_fenicsx.muscles.coupling`). Its potential is -F·x, so it adds

    residual   r_k = -F a_k        (on the three displacement dofs of node k)
    Jacobian   0                   (F does not depend on u and x is linear in u)

to the SNES system. This is how the upper-body gravity loads of docs/model.md §6.1 are applied to their
vertebrae: never as a point load on a node. Units: N, mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from spine_fenicsx import _compat  # noqa: F401  (loads MPI before dolfinx/petsc4py)

# isort: split
from mpi4py import MPI  # noqa: E402
from petsc4py import PETSc  # noqa: E402

from spine_fenicsx.muscles.coupling import GatheredDofs, PointAttachment  # noqa: E402


class DeadPointForces:
    """A set of dead forces F_i(t) at attached points (collective; owned rows only).

    Args:
        comm: the solver's communicator.
        attachments: the load points (identical on every rank).
        forces: the full force vector of each point (N), reached when ``scale`` = 1.
        scale: t -> load factor (e.g. a linear ramp); called by :meth:`set_time`.
        names: labels for reports.
    """

    def __init__(
        self,
        comm: MPI.Comm,
        attachments: Sequence[PointAttachment],
        forces: Sequence[Sequence[float]],
        scale: Callable[[float], float] = lambda _t: 1.0,
        names: Sequence[str] | None = None,
    ) -> None:
        self.comm = comm
        self.attachments = list(attachments)
        self.forces = np.asarray(forces, dtype=float).reshape(len(self.attachments), 3)
        self.scale = scale
        self.factor = 0.0
        self.names = list(names) if names is not None else [a.name for a in self.attachments]
        self.gathered = GatheredDofs(comm, self.attachments)
        for a in self.attachments:
            if not a.is_fixed and not np.isclose(a.weights.sum(), 1.0, rtol=1e-10, atol=1e-12):
                raise ValueError(
                    f"load point {a.name!r}: coupling weights sum to {a.weights.sum()}, not 1"
                )

    def set_time(self, t: float) -> None:
        """Set the load factor for the step ending at ``t``."""
        self.factor = float(self.scale(t))

    def current_forces(self) -> np.ndarray:
        """Forces applied now (N), one row per point."""
        return self.factor * self.forces

    def add_residual(self, x: PETSc.Vec, b: PETSc.Vec) -> None:
        """Add -F a_k on the coupling dofs (collective)."""
        r = np.zeros(self.gathered.dofs.size)
        F = self.current_forces()
        for i, a in enumerate(self.attachments):
            if a.is_fixed:
                continue
            contrib = -a.weights[:, None] * F[i][None, :]  # (m, 3)
            np.add.at(r, self.gathered.index[i].reshape(-1), contrib.reshape(-1))
        self.gathered.add_vector(x, b, r)

    def add_jacobian(self, x: PETSc.Vec, A: PETSc.Mat) -> None:
        """Dead load on a linear coupling: no Jacobian term."""
        return None

    def coupled_dofs(self) -> list[np.ndarray]:
        """None: a dead force adds nothing to the Jacobian."""
        return []

    def positions(self, x: PETSc.Vec) -> np.ndarray:
        """Current positions of the load points (mm; collective)."""
        vals = self.gathered.values(x)
        return np.array([self.gathered.position(a, i, vals) for i, a in enumerate(self.attachments)])
