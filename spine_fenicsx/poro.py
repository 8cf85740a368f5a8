"""Bind the osmo-poro-hyperelastic weak form (``forms/poro.py``) to a mesh and solve it.

:class:`PoroModel` owns the mixed Taylor-Hood space W = P2^3 x P1, the current and previous states,
the region laws, boundary conditions, time-dependent loads and the SNES problem. It also provides
the admissibility check of every converged step (J > 0 everywhere, J above the solid fraction in
porous regions: docs/model.md §4, docs/model.md §8.2, R4) and the integral measurements used in
reports (region averages, fluid volume, boundary means).

Units: mm, N, MPa, s.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spine_fenicsx import _compat  # noqa: F401

# isort: split

import basix  # noqa: E402
import basix.ufl  # noqa: E402
import dolfinx  # noqa: E402
import dolfinx.fem  # noqa: E402
import ufl  # noqa: E402
from dolfinx import default_scalar_type  # noqa: E402
from mpi4py import MPI  # noqa: E402

from spine_fenicsx.config import ConfigError, OsmoticConfig  # noqa: E402
from spine_fenicsx.forms import constitutive as cl  # noqa: E402
from spine_fenicsx.forms import poro as pf  # noqa: E402
from spine_fenicsx.materials import (  # noqa: E402
    ElasticMaterial,
    PoroMaterial,
    cF0_for_pressure,
    rt,
)
from spine_fenicsx.solver import (  # noqa: E402
    REUSE_CONTRACTION,
    DiscreteContribution,
    SNESProblem,
    SolveRecord,
)


class AdmissibilityError(RuntimeError):
    """A converged state is not physical (inverted or over-compacted material)."""


@dataclass
class Region:
    """A group of cell tags sharing one material.

    Attributes:
        name: region name (used in messages and reports).
        tags: cell tag values of the region.
        material: PoroMaterial (disc tissue) or ElasticMaterial (bone).
        fibres: reference fibre directions (unit vectors, UFL expressions or Functions) of the
            fibre families of a porous material with ``fibre_k1 > 0``.
        fibre_moduli: optional (k1, k2) fields (e.g. cellwise constant Functions of a regional
            fibre law) that replace the material's constants ``fibre_k1``, ``fibre_k2``.
        rigid: the region moves rigidly (its nodes are tied to rigid bodies by the solver's
            reduction, spine_fenicsx.rigid): it carries no strain and is left out of the residual.
    """

    name: str
    tags: tuple[int, ...]
    material: PoroMaterial | ElasticMaterial
    fibres: Sequence[Any] = ()
    fibre_moduli: tuple[Any, Any] | None = None
    rigid: bool = False

    @property
    def porous(self) -> bool:  # noqa: D102
        return isinstance(self.material, PoroMaterial)


@dataclass
class TimeFunction:
    """A Constant whose value is a function of time, updated before each solve."""

    constant: dolfinx.fem.Constant
    value: Callable[[float], Any]


@dataclass
class StepCheck:
    """Result of the admissibility check of a converged state."""

    ok: bool
    min_J: float
    message: str = ""
    per_region: dict[str, float] = field(default_factory=dict)


class PoroModel:
    """Mixed u-p finite-strain biphasic model with Donnan swelling on a tagged mesh.

    Args:
        mesh: the dolfinx mesh (mm).
        cell_tags: region tags of the cells.
        facet_tags: boundary/interface tags of the facets.
        regions: the regions and their materials; every cell must belong to one.
        osmotic: Donnan bath data.
        quadrature_degree: quadrature degree of every volume and surface form.
        u_degree, p_degree: Lagrange degrees of displacement and pressure (Taylor-Hood 2/1).
    """

    def __init__(
        self,
        mesh: dolfinx.mesh.Mesh,
        cell_tags: dolfinx.mesh.MeshTags,
        facet_tags: dolfinx.mesh.MeshTags | None,
        regions: Sequence[Region],
        osmotic: OsmoticConfig | None = None,
        *,
        quadrature_degree: int = 4,
        u_degree: int = 2,
        p_degree: int = 1,
    ) -> None:
        self.mesh = mesh
        self.comm = mesh.comm
        self.cell_tags = cell_tags
        self.facet_tags = facet_tags
        self.regions = list(regions)
        self.osmotic = osmotic or OsmoticConfig()
        self.qdeg = quadrature_degree
        self._check_mesh()
        gdim = mesh.geometry.dim
        Pu = basix.ufl.element("Lagrange", mesh.basix_cell(), u_degree, shape=(gdim,))
        Pp = basix.ufl.element("Lagrange", mesh.basix_cell(), p_degree)
        self.W = dolfinx.fem.functionspace(mesh, basix.ufl.mixed_element([Pu, Pp]))
        self.V, self.V_to_W = self.W.sub(0).collapse()
        self.Q, self.Q_to_W = self.W.sub(1).collapse()
        self.w = dolfinx.fem.Function(self.W, name="state")
        self.w_n = dolfinx.fem.Function(self.W, name="state_n")
        self.u, self.p = ufl.split(self.w)
        self.u_n, _ = ufl.split(self.w_n)
        self.v, self.q = ufl.TestFunctions(self.W)
        md = {"quadrature_degree": quadrature_degree}
        self.dx = ufl.Measure("dx", domain=mesh, subdomain_data=cell_tags, metadata=md)
        self.ds = ufl.Measure("ds", domain=mesh, subdomain_data=facet_tags, metadata=md)
        self.dS = ufl.Measure("dS", domain=mesh, subdomain_data=facet_tags, metadata=md)
        self.t = dolfinx.fem.Constant(mesh, default_scalar_type(0.0))
        self.dt = dolfinx.fem.Constant(mesh, default_scalar_type(1.0))
        self.osmotic_scale = dolfinx.fem.Constant(mesh, default_scalar_type(1.0))
        osm = self.osmotic
        self.osm = pf.Osmotic(
            c_bath=osm.c_bath, RT=rt(osm.temperature), phi=osm.phi, scale=self.osmotic_scale
        )
        self.laws: dict[str, pf.RegionLaw] = {}
        for reg in self.regions:
            self.laws[reg.name] = self._region_law(reg)
            self._check_unit_fibres(reg)
        self.bcs: list[dolfinx.fem.DirichletBC] = []
        self.tractions: list[tuple[Any, Any]] = []
        self.time_functions: list[TimeFunction] = []
        self.contributions: list[DiscreteContribution] = []
        self._bc_functions: list[tuple[dolfinx.fem.Function, Callable[[float], float]]] = []
        self.problem: SNESProblem | None = None
        self._released = False
        self._residual_form: Any = None
        self._fix_dry_pressure()

    # -- set-up ----------------------------------------------------------------------------------
    def _check_mesh(self) -> None:
        """Refuse degenerate/inverted meshes and untagged cells (docs/model.md §8.2, R4)."""
        tdim = self.mesh.topology.dim
        n_local = self.mesh.topology.index_map(tdim).size_local
        tagged = np.zeros(n_local, dtype=bool)
        known: set[int] = set()
        for reg in self.regions:
            known.update(reg.tags)
            for tag in reg.tags:
                cells = self.cell_tags.find(tag)
                tagged[cells[cells < n_local]] = True
            count = sum(
                self.comm.allreduce(int(np.count_nonzero(self.cell_tags.find(t) < n_local)))
                for t in reg.tags
            )
            if count == 0:
                raise ConfigError(
                    f"region {reg.name!r}: cell tag(s) {list(reg.tags)} have no cells in the mesh"
                    " (counted over all ranks)"
                )
        n_untagged = self.comm.allreduce(int(np.count_nonzero(~tagged)))
        if n_untagged:
            raise ConfigError(f"{n_untagged} cells belong to no region (tags {sorted(known)})")
        # Cell volumes from the geometry: an inverted or flat cell is refused at start.
        x = self.mesh.geometry.x
        dofs = self.mesh.geometry.dofmaps[0][:n_local]
        if tdim == 3 and dofs.shape[1] >= 4:
            a, b, c, d = (x[dofs[:, i]] for i in range(4))
            vol = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0
            hmax = np.max(np.linalg.norm(b - a, axis=1), initial=1.0)
            rel = np.abs(vol) / max(hmax, 1e-300) ** 3
            bad = int(np.count_nonzero(rel < 1e-10))
            nbad = self.comm.allreduce(bad)
            if nbad:
                raise AdmissibilityError(f"the mesh has {nbad} degenerate (zero-volume) cells")

    def _region_law(self, reg: Region) -> pf.RegionLaw:
        dxr = self.dx(reg.tags) if len(reg.tags) > 1 else self.dx(reg.tags[0])
        mat = reg.material
        if isinstance(mat, ElasticMaterial):
            return pf.RegionLaw(dx=dxr, G=mat.G, K=mat.K)
        cF0 = 0.0
        if mat.delta_pi0 > 0:
            cF0 = cF0_for_pressure(
                mat.delta_pi0, self.osmotic.c_bath, self.osmotic.temperature, self.osmotic.phi
            )
        fibres = []
        if mat.fibre_k1 > 0:
            if not reg.fibres:
                raise ConfigError(
                    f"region {reg.name!r}: fibre_k1 = {mat.fibre_k1} > 0 but no fibre field given"
                )
            k1, k2 = reg.fibre_moduli or (mat.fibre_k1, mat.fibre_k2)
            fibres = [(a, k1, k2) for a in reg.fibres]
        return pf.RegionLaw(
            dx=dxr,
            G=mat.G,
            K=mat.K,
            porous=True,
            e0=mat.e0,
            k0=mat.k0,
            M=mat.M,
            cF0=cF0,
            fibres=fibres,
            fibre_kappa=mat.fibre_kappa,
        )

    def _check_unit_fibres(self, reg: Region) -> None:
        """Fibre directions must be unit vectors at every quadrature point of the region."""
        if not self.laws[reg.name].fibres:
            return
        cells = self.region_cells(reg.name, owned=True)
        pts, _ = basix.make_quadrature(self.mesh.basix_cell(), self.qdeg)
        worst = 0.0
        for i, (a0, _, _) in enumerate(self.laws[reg.name].fibres):
            # (x a Constant of the mesh: ties a constant field to the mesh). The Expression is
            # compiled on every rank (collective), also on a rank without cells of the region.
            one = dolfinx.fem.Constant(self.mesh, default_scalar_type(1.0))
            norm = ufl.sqrt(ufl.dot(a0, a0)) * one
            expr = dolfinx.fem.Expression(norm, pts)
            if len(cells):
                vals = expr.eval(self.mesh, cells)
                worst = max(worst, float(np.max(np.abs(np.asarray(vals) - 1.0))))
            worst = self.comm.allreduce(worst, op=MPI.MAX)
            if worst > 1e-8:
                raise ConfigError(
                    f"region {reg.name!r}: fibre family {i} is not a unit vector field "
                    f"(max | |a| - 1 | = {worst:.3g}); fibre directions must be normalised"
                )

    def region_cells(self, *names: str, owned: bool = False) -> np.ndarray:
        """Local cells (sorted, int32) of the named regions; ``owned``: without ghost cells."""
        tags = [t for r in self.regions if r.name in names for t in r.tags]
        if not tags:
            return np.zeros(0, dtype=np.int32)
        cells = np.unique(np.concatenate([self.cell_tags.find(t) for t in tags])).astype(np.int32)
        if owned:
            cells = cells[cells < self.mesh.topology.index_map(self.mesh.topology.dim).size_local]
        return cells

    def _cells_of(self, porous: bool | None = None, rigid: bool | None = None) -> np.ndarray:
        """Local cells of the regions that are (not) porous and (not) rigid (None: either)."""
        tags = [t for r in self.regions if porous in (None, r.porous) and rigid in (None, r.rigid)
                for t in r.tags]
        if not tags:
            return np.zeros(0, dtype=np.int32)
        return np.unique(np.concatenate([self.cell_tags.find(t) for t in tags])).astype(np.int32)

    def rigid_only_pressure_dofs(self) -> np.ndarray:
        """Owned W-local pressure dofs that only rigid cells touch (none in the forms)."""
        tdim = self.mesh.topology.dim
        rigid = self._cells_of(rigid=True)
        if self.comm.allreduce(len(rigid)) == 0:
            return np.zeros(0, dtype=np.int32)
        Q = (self.W.sub(1), self.Q)
        dofs_r = dolfinx.fem.locate_dofs_topological(Q, tdim, rigid)[0]
        dofs_o = dolfinx.fem.locate_dofs_topological(Q, tdim, self._cells_of(rigid=False))[0]
        only = np.setdiff1d(dofs_r, dofs_o)
        n_owned = self.W.dofmap.index_map.size_local * self.W.dofmap.index_map_bs
        return only[only < n_owned].astype(np.int32)

    def _fix_dry_pressure(self) -> None:
        """P = 0 on pressure dofs that no porous cell touches (bone interior).

        Dofs that only rigid cells touch are left out: no form reaches them, so a Dirichlet
        diagonal there would be a new nonzero outside the matrix's sparsity (PETSc reallocates
        the matrix once per such entry). The rigid bodies' reduction removes them from the
        system instead (:meth:`rigid_only_pressure_dofs`).
        """
        dry = self._cells_of(porous=False, rigid=False)
        wet = self._cells_of(porous=True)
        tdim = self.mesh.topology.dim
        ndry = self.comm.allreduce(len(dry))
        if ndry == 0:
            self._dry_p_dofs = np.zeros(0, dtype=np.int32)
            return
        dofs_dry = dolfinx.fem.locate_dofs_topological((self.W.sub(1), self.Q), tdim, dry)
        dofs_wet = dolfinx.fem.locate_dofs_topological((self.W.sub(1), self.Q), tdim, wet)
        keep = ~np.isin(dofs_dry[1], dofs_wet[1])
        sel = [dofs_dry[0][keep], dofs_dry[1][keep]]
        zero = dolfinx.fem.Function(self.Q)
        self.bcs.append(dolfinx.fem.dirichletbc(zero, sel, self.W.sub(1)))

    def facets(self, tag: int | str) -> np.ndarray:
        """Facets with a tag; a tag with no facet on any rank is an error."""
        if self.facet_tags is None:
            raise ConfigError("the mesh has no facet tags")
        ids = self.facet_tags.find(int(tag))
        if self.comm.allreduce(len(ids)) == 0:
            raise ConfigError(f"facet tag {tag} has no facets (counted over all ranks)")
        return ids

    def fix_displacement(
        self,
        tag: int,
        components: Sequence[int] = (0, 1, 2),
        value: float | Callable[[float], float] = 0.0,
    ) -> None:
        """Dirichlet u_i = value (mm) on the facets with ``tag``; ``value`` may be a function of t."""
        fdim = self.mesh.topology.dim - 1
        facets = self.facets(tag)
        for i in components:
            Wi = self.W.sub(0).sub(i)
            Vi, _ = Wi.collapse()
            dofs = dolfinx.fem.locate_dofs_topological((Wi, Vi), fdim, facets)
            g = dolfinx.fem.Function(Vi)
            if callable(value):
                self._bc_functions.append((g, value))
            else:
                g.x.array[:] = value
            self.bcs.append(dolfinx.fem.dirichletbc(g, dofs, Wi))

    def drain(self, tag: int) -> None:
        """Free draining: p = 0 on the facets with ``tag``."""
        fdim = self.mesh.topology.dim - 1
        dofs = dolfinx.fem.locate_dofs_topological((self.W.sub(1), self.Q), fdim, self.facets(tag))
        zero = dolfinx.fem.Function(self.Q)
        self.bcs.append(dolfinx.fem.dirichletbc(zero, dofs, self.W.sub(1)))

    def add_traction(self, tag: int, value: Callable[[float], Sequence[float]]) -> None:
        """A nominal traction t0(t) (MPa, vector, per reference area) on the facets ``tag``."""
        self.facets(tag)
        gdim = self.mesh.geometry.dim
        c = dolfinx.fem.Constant(self.mesh, np.zeros(gdim, dtype=default_scalar_type))
        self.tractions.append((c, self.ds(int(tag))))
        self.time_functions.append(TimeFunction(c, value))

    def add_time_function(self, constant: dolfinx.fem.Constant, value: Callable) -> None:
        """Update ``constant`` to ``value(t)`` before every solve."""
        self.time_functions.append(TimeFunction(constant, value))

    def residual_form(self, without: Sequence[str] = ()) -> ufl.Form:
        """The full residual (volume terms of all regions but rigid ones + tractions).

        ``without``: names of regions also left out (the predictor's Jacobian, which holds
        them rigid); a name that is not a region is refused.
        """
        unknown = sorted(set(without) - {r.name for r in self.regions})
        if unknown:
            raise ValueError(f"residual_form(without=...): no region named {unknown}; the "
                             f"regions are {[r.name for r in self.regions]}")
        return pf.residual(
            self.u,
            self.p,
            self.v,
            self.q,
            self.u_n,
            self.dt,
            [self.laws[r.name] for r in self.regions if not r.rigid and r.name not in without],
            self.osm,
            self.tractions,
        )

    def build(self, prefix: str = "spine_", petsc_options: dict | None = None,
              method: str = "reuse",
              reuse_contraction: float = REUSE_CONTRACTION) -> SNESProblem:
        """Compile the forms and create the SNES problem (``method``: see spine_fenicsx.solver)."""
        self.problem = SNESProblem(
            self.residual_form(),
            self.w,
            self.bcs,
            prefix=prefix,
            petsc_options=petsc_options,
            contributions=self.contributions,
            method=method,
            reuse_contraction=reuse_contraction,
        )
        return self.problem

    # -- time stepping interface -----------------------------------------------------------------
    def set_time(self, t: float, dt: float) -> None:
        """Set t, dt and every time-dependent value for the step ending at ``t``."""
        self.t.value = t
        self.dt.value = dt
        for tf in self.time_functions:
            tf.constant.value = tf.value(t)
        for g, fn in self._bc_functions:
            g.x.array[:] = fn(t)

    def solve_step(self) -> SolveRecord:
        """One backward-Euler step from ``w_n`` to ``w`` (time already set)."""
        if self._released:
            raise RuntimeError("this model's solver was released at the end of its run "
                               "(PoroModel.release); create a new simulation to solve again")
        if self.problem is None:
            self.build()
        assert self.problem is not None
        return self.problem.solve()

    def release(self) -> None:
        """Free the SNES, matrix and vectors (collective); the fields w, w_n stay usable.

        The drivers call it at the end of a run: without it every run left its PETSc objects (and
        MUMPS's factor) behind in a process that runs several (``refine``, ``sweep``, the
        benchmarks): the peak memory of one process grew by about 1 GB per rank per spine run on
        the default mesh (0.6 GB on coarse).
        """
        if self.problem is not None:
            self.problem.destroy()
            self.problem = None
            self._released = True

    def commit(self) -> None:
        """Accept the current state: w_n <- w."""
        self.w_n.x.array[:] = self.w.x.array
        self.w_n.x.scatter_forward()

    def restore(self) -> None:
        """Reject the current state: w <- w_n (bit-for-bit the last converged state)."""
        self.w.x.array[:] = self.w_n.x.array
        self.w.x.scatter_forward()

    # -- admissibility ---------------------------------------------------------------------------
    def _quadrature_J(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cell_type = self.mesh.basix_cell()
        pts, _ = basix.make_quadrature(cell_type, self.qdeg)
        J = ufl.det(ufl.Identity(self.mesh.geometry.dim) + ufl.grad(self.u))
        expr = dolfinx.fem.Expression(J, pts)
        vals = expr.eval(self.mesh, cells) if len(cells) else np.zeros((0, len(pts)))
        # (a region may have no cells on this rank: the shape must not be inferred)
        return np.asarray(vals).reshape(len(cells), len(pts)), pts

    def check_state(self) -> StepCheck:
        """Min J over quadrature points per region (MPI reduction) and NaN detection.

        Rejects J <= 0 anywhere, and J <= solid fraction 1/(1 + e0) in porous regions; the
        message names the region, the value and the location (reference coordinates).
        """
        tdim = self.mesh.topology.dim
        per_region: dict[str, float] = {}
        worst_msg = ""
        ok = True
        if not np.all(np.isfinite(self.w.x.array)):
            nbad = 1
        else:
            nbad = 0
        if self.comm.allreduce(nbad):
            return StepCheck(False, float("nan"), "the state contains NaN/Inf", {})
        global_min = np.inf
        for reg in self.regions:
            cells = self.region_cells(reg.name, owned=True)
            vals, _ = self._quadrature_J(cells)
            local_min = float(vals.min()) if vals.size else np.inf
            where = np.zeros(3)
            if vals.size:
                c = cells[int(np.argmin(vals.min(axis=1)))]
                where = dolfinx.mesh.compute_midpoints(self.mesh, tdim, np.array([c], np.int32))[0]
            gmin, owner = self.comm.allreduce((local_min, self.comm.rank), op=MPI.MINLOC)
            where = self.comm.bcast(where, root=owner)
            per_region[reg.name] = gmin
            global_min = min(global_min, gmin)
            limit = reg.material.solid_fraction if isinstance(reg.material, PoroMaterial) else 0.0
            if gmin <= limit and ok:
                ok = False
                what = (
                    f"the solid fraction 1/(1+e0) = {limit:.4g}" if limit > 0 else "zero (inverted)"
                )
                worst_msg = (
                    f"J = {gmin:.6g} in region {reg.name!r} at reference position "
                    f"({where[0]:.3f}, {where[1]:.3f}, {where[2]:.3f}) mm is at or below {what}"
                )
        return StepCheck(ok, global_min, worst_msg, per_region)

    # -- measurements ----------------------------------------------------------------------------
    def integrate(self, expr, measure) -> float:
        """Assemble a scalar integral and sum over ranks."""
        form = dolfinx.fem.form(expr * measure)
        return self.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)

    def jacobian_expr(self):
        """J = det F of the current state (UFL)."""
        return ufl.det(ufl.Identity(self.mesh.geometry.dim) + ufl.grad(self.u))

    def fluid_volume_change(self, region_names: Sequence[str] | None = None) -> float:
        """Net fluid volume gained since the reference state, int (J - 1) dX (mm^3)."""
        total = 0.0
        for reg in self.regions:
            if reg.porous and (region_names is None or reg.name in region_names):
                total += self.integrate(self.jacobian_expr() - 1, self.laws[reg.name].dx)
        return total

    def osmotic_pressure_expr(self, region: str):
        """Donnan pressure of a region (UFL, MPa); 0 if it has no fixed charges."""
        law = self.laws[region]
        if not law.porous or not pf._nonzero(law.cF0):
            return ufl.as_ufl(0.0)
        return pf.osmotic_pressure(self.jacobian_expr(), law, self.osm)

    def hydrostatic_pressure_expr(self, region: str):
        """Total hydrostatic pressure -tr(sigma)/3 of a region (UFL, MPa)."""
        return pf.total_hydrostatic_pressure(self.u, self.p, self.laws[region], self.osm)

    def ball_average(self, expr, region: str, centre: Sequence[float], radius: float) -> float:
        """Weighted average of ``expr`` over the part of ``region`` near ``centre``.

        The weight w = (1 - |X - c|^2 / R^2)^2 for |X - c| < R (reference configuration: a
        material region, like a transducer that moves with the tissue) is smooth, so the
        average does not jump when quadrature points enter or leave the ball as the mesh is
        refined (a sharp 0/1 indicator does).
        """
        X = ufl.SpatialCoordinate(self.mesh)
        c = ufl.as_vector([float(v) for v in centre])
        s = 1.0 - ufl.dot(X - c, X - c) / radius**2
        w = ufl.conditional(ufl.gt(s, 0.0), s**2, 0.0)
        dxr = self.laws[region].dx
        vol = self.integrate(w, dxr)
        if vol <= 0:
            raise ConfigError(
                f"no quadrature point of region {region!r} lies within {radius} mm of {list(centre)}"
            )
        return self.integrate(w * expr, dxr) / vol

    def facet_mean(self, expr, tag: int) -> float:
        """Mean of ``expr`` over the (reference) facets with ``tag``, exterior or interior.

        On interior facets (interfaces) the average of the two sides is used.
        """
        one = ufl.as_ufl(1.0)
        tag = int(tag)
        area = self.integrate(one, self.ds(tag)) + self.integrate(one, self.dS(tag))
        if area <= 0:
            raise ConfigError(f"facet tag {tag} has zero area")
        total = self.integrate(expr, self.ds(tag)) + self.integrate(ufl.avg(expr), self.dS(tag))
        return total / area

    def fibre_stretch_expr(self, region: str, family: int = 0):
        """Stretch of fibre family ``family`` of a region (UFL)."""
        a0 = self.laws[region].fibres[family][0]
        F = ufl.Identity(self.mesh.geometry.dim) + ufl.grad(self.u)
        return cl.fibre_stretch(F, a0)

    # -- reactions (consistent nodal forces and fluxes) ------------------------------------------
    def boundary_dofs(
        self, tag: int, field_: str = "u", component: int | None = None
    ) -> np.ndarray:
        """Local indices into ``w.x.array`` of the dofs of ``field_`` ('u' or 'p') on facets ``tag``."""
        fdim = self.mesh.topology.dim - 1
        facets = self.facets(tag)
        if field_ == "p":
            sub = self.W.sub(1)
        else:
            sub = self.W.sub(0) if component is None else self.W.sub(0).sub(component)
        sub_c, _ = sub.collapse()
        return dolfinx.fem.locate_dofs_topological((sub, sub_c), fdim, facets)[0]

    def reaction(self, dofs: np.ndarray) -> float:
        """Sum of the unconstrained residual over ``dofs`` (owned part, summed over ranks).

        For displacement dofs this is the consistent reaction force (N) that the constraint
        exerts; for pressure dofs it is -dt times the net fluid volume flow *into* the body
        through them (mm^3), by the sign convention of ``forms/poro.py``.
        """
        if self._residual_form is None:
            self._residual_form = dolfinx.fem.form(self.residual_form())
        b = dolfinx.fem.assemble_vector(self._residual_form)
        b.scatter_reverse(dolfinx.la.InsertMode.add)
        n_owned = self.W.dofmap.index_map.size_local * self.W.dofmap.index_map_bs
        d = dofs[dofs < n_owned]
        return self.comm.allreduce(float(np.sum(b.array[d])), op=MPI.SUM)
