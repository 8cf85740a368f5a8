"""The L3-S1 spine simulations: standing, standing-no-muscles, night-rest, standing-after-rest.

The geometry (``spine_fenicsx.geometry``) gives the tagged mesh, the landmarks and the fascicle and
ligament tables; this module puts together (docs/model.md §2–§7):

- the osmo-poro-hyperelastic discs (NP, AF with the annulus fibre field, CEP) and elastic bone and
  facet cartilage (:class:`~spine_fenicsx.poro.PoroModel`);
- fixed: the lower face of the L5/S1 disc (S1 endplate), the bottom of S1 and the S1 upper facets;
  drainage p = 0 on the outer annulus and on the CEP-bone interfaces;
- the 46 fascicles and the ligament lines as line elements (distributing patch couplings on the
  bone surface; fixed pelvic, sacral and femoral points; the LTpTh thoracic point carried by L3);
- frictionless penalty contact of the facet cartilage (switchable);
- the upper-body gravity loads (``spine_fenicsx.loads``) as dead forces on rigid-fit couplings of
  the vertebral bodies (:mod:`spine_fenicsx.point_loads`), ramped linearly.

Protocols are data (``configs/<name>.toml``): an optional free-swelling rest, then an optional
load ramp and hold. ``standing-after-rest`` restarts from the checkpoint that ``night-rest`` wrote.
The Donnan pressure is switched on at t = 0 as a step from the reference state (docs/model.md §4.3).

Units: mm, N, MPa, s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from spine_fenicsx import _compat  # noqa: F401

# isort: split

import dolfinx  # noqa: E402
import dolfinx.fem  # noqa: E402
import dolfinx.fem.petsc  # noqa: E402
import ufl  # noqa: E402
from mpi4py import MPI  # noqa: E402
from petsc4py import PETSc  # noqa: E402

from spine_fenicsx.config import (  # noqa: E402
    ConfigError,
    OsmoticConfig,
    SolverConfig,
    TimeConfig,
    from_dict,
    load_toml,
    merge,
    param,
    to_dict,
)
from spine_fenicsx.geometry import (  # noqa: E402
    DISCS,
    MESH_LEVELS,
    VERTEBRAE,
    SpineMesh,
    build_spine_mesh,
    interpolate_annulus_fibres,
)
from spine_fenicsx.geometry.params import SIZE_FACTOR_RANGE  # noqa: E402
from spine_fenicsx.kinematics import level_kinematics, rigid_fit  # noqa: E402
from spine_fenicsx.loads import gravity_loads  # noqa: E402
from spine_fenicsx.materials import (  # noqa: E402
    BONE,
    ElasticMaterial,
    PoroMaterial,
    disc_materials,
    merge_disc_material_tables,
)
from spine_fenicsx.muscles.contact import PenaltyContact, facet_contact  # noqa: E402
from spine_fenicsx.muscles.coupling import (  # noqa: E402
    DisplacementNodes,
    GatheredDofs,
    PointAttachment,
    _allgather_rows,
    affine_fit_weights,
    displacement_nodes,
    facets_within,
    fixed_attachment,
    patch_attachment,
)
from spine_fenicsx.muscles.law import load_group_constants  # noqa: E402
from spine_fenicsx.muscles.ligaments import (  # noqa: E402
    LigamentForce,
    line_areas,
    load_ligament_laws,
)
from spine_fenicsx.muscles.line_elements import FascicleForce, LineElements  # noqa: E402
from spine_fenicsx.muscles.output import LineMeshWriter  # noqa: E402
from spine_fenicsx.output import CSVHistory, FieldWriter, RunFolder, log0, mesh_hash  # noqa: E402
from spine_fenicsx.point_loads import DeadPointForces  # noqa: E402
from spine_fenicsx.poro import PoroModel, Region, StepCheck  # noqa: E402
from spine_fenicsx.simulations import driver as drv  # noqa: E402
from spine_fenicsx.simulations import resume as rs  # noqa: E402
from spine_fenicsx.simulations import spine_checkpoint as ckpt  # noqa: E402
from spine_fenicsx.simulations.registry import SPINE_SIMULATIONS  # noqa: E402
from spine_fenicsx.solver import SolveRecord  # noqa: E402
from spine_fenicsx.timestepping import RunResult, StepInfo  # noqa: E402

#: The four simulations of docs/model.md §6.1 (name -> packaged protocol file).
SIMULATIONS = SPINE_SIMULATIONS

_MATS = disc_materials()

#: Facet cartilage: linear-elastic E = 10 MPa, nu = 0.4, as tabulated for lumbar FE models in
#: J. Orthop. Surg. Res. 16:2237 (2021) (the same table as the bony endplate of materials.BONE).
FACET_CARTILAGE = ElasticMaterial(E=10.0, nu=0.4)

#: Upper vertebra carrying each gravity load (docs/model.md §6.1: the load at a level acts on the vertebra
#: above the disc).
LOAD_VERTEBRA = {"L3/L4": "L3", "L4/L5": "L4", "L5/S1": "L5"}

#: Pure-moment load cases of the range-of-motion test: the moment vector's axis (global frame, x to
#: the subject's left, y anterior, z cranial) and sense, after the sign conventions of
#: ``spine_fenicsx.kinematics`` (flexion = -x rotation, left bending = +y, left axial rotation = -z).
MOMENT_CASES: dict[str, tuple[float, float, float]] = {
    "flexion": (-1.0, 0.0, 0.0),
    "extension": (1.0, 0.0, 0.0),
    "lateral_bending_left": (0.0, 1.0, 0.0),
    "lateral_bending_right": (0.0, -1.0, 0.0),
    "axial_rotation_left": (0.0, 0.0, -1.0),
    "axial_rotation_right": (0.0, 0.0, 1.0),
}
#: Arm of the force couple that makes the pure moment (mm; any arm gives the same moment).
COUPLE_ARM = 20.0
#: Rigid-fit levels of the kinematics: name -> (upper, lower vertebra); S1 is fixed.
KINEMATIC_LEVELS = {"L3L4": ("L3", "L4"), "L4L5": ("L4", "L5"), "L5S1": ("L5", "S1"),
                    "L3S1": ("L3", "S1")}

#: Local and global muscle groups (docs/model.md §3).
LOCAL_GROUPS = ("MF", "LTpL", "ILpL")


# -- configuration ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProtocolConfig:
    """Phases (s): free swelling without load, then a linear load ramp and a hold.

    ``restart_from`` names the run folder whose checkpoint gives the initial state (and time);
    empty for the reference state at t = 0.
    """

    rest_time: float = param(0.0, unit="s", ge=0, doc="free swelling without external load")
    gravity: bool = param(True, doc="apply the upper-body gravity loads after the rest")
    ramp_time: float = param(60.0, unit="s", ge=0, doc="linear ramp of the gravity loads")
    hold_time: float = param(0.0, unit="s", ge=0, doc="hold of the full loads")
    load_scale: float = param(1.0, ge=0, le=5, doc="factor on the tabulated gravity loads")
    dt_max_ramp: float = param(15.0, unit="s", gt=0, doc="largest step during the ramp")
    restart_from: str = param("", doc="run folder whose checkpoint is the initial state")
    moment_case: str = param(
        "none", choices=("none", *MOMENT_CASES),
        doc="pure moment on L3 through a rigid coupling (range-of-motion test)",
    )
    moment: float = param(
        7.5, unit="N*m", gt=0, le=15,
        doc="magnitude of the pure moment at the end of the ramp (its sense is the load case's)",
    )
    moment_steps: int = param(
        5, ge=1, le=50, doc="equal moment increments of the ramp (a step ends at each)"
    )

    @property
    def loaded(self) -> bool:
        """True when a load (gravity or a moment) is ramped after the rest."""
        return self.gravity or self.moment_case != "none"

    def validate(self, prefix: str) -> None:  # noqa: D102
        p = f"{prefix}." if prefix else ""
        if self.loaded and not self.ramp_time > 0:
            raise ConfigError(
                f"{p}ramp_time = {self.ramp_time}: must be > 0 when a load (gravity or "
                f"moment_case = {self.moment_case!r}) is applied"
            )
        if self.moment_case != "none" and not self.restart_from and not self.rest_time > 0:
            raise ConfigError(
                f"{p}rest_time = {self.rest_time}: a moment applied from the reference state "
                "needs rest_time > 0 (at least one step with the Donnan switch-on alone; in the "
                "same step as the moment Newton does not converge), or restart_from a swollen "
                "state"
            )
        if self.rest_time + self.ramp_time + self.hold_time <= 0:
            raise ConfigError(f"{p}rest_time + ramp_time + hold_time must be > 0 s")


@dataclass(frozen=True)
class MeshConfig:
    """Mesh level of the geometry (``spine_fenicsx.geometry.MESH_LEVELS``) or a size factor."""

    level: str = param("default", choices=tuple(MESH_LEVELS))
    size_factor: float = param(0.0, ge=0, le=SIZE_FACTOR_RANGE[1],
                               doc="overrides the level when > 0 (then within SIZE_FACTOR_RANGE)")

    def validate(self, prefix: str) -> None:  # noqa: D102
        lo, hi = SIZE_FACTOR_RANGE
        if self.size_factor and not lo <= self.size_factor <= hi:
            raise ConfigError(f"{prefix}.size_factor = {self.size_factor:g}: allowed 0 (use the "
                              f"level) or [{lo:g}, {hi:g}]")

    def spec(self) -> str | float:
        """What :func:`build_spine_mesh` takes."""
        return self.size_factor if self.size_factor > 0 else self.level


@dataclass(frozen=True)
class MaterialsConfig:
    """Disc tissues (data/ivd_materials.csv via materials.disc_materials) and facet cartilage."""

    nucleus_pulposus: PoroMaterial = field(default_factory=lambda: _MATS["nucleus_pulposus"])
    annulus_fibrosus: PoroMaterial = field(default_factory=lambda: _MATS["annulus_fibrosus"])
    cartilage_endplate: PoroMaterial = field(default_factory=lambda: _MATS["cartilage_endplate"])
    facet_cartilage: ElasticMaterial = field(default_factory=lambda: FACET_CARTILAGE)


@dataclass(frozen=True)
class MusclesConfig:
    """Fascicles and ligaments as line elements."""

    fascicles: bool = param(True, doc="the 46 fascicles of data/fascicles.csv")
    ligaments: bool = param(True, doc="the ligament lines of data/ligaments_landmarks.csv")
    patch_radius: float = param(3.0, unit="mm", gt=0, doc="attachment patch radius (grown to >= 1 facet)")
    carried_grid: int = param(3, ge=2, le=6, doc="n^3 L3 body nodes carry the thoracic point")
    cce_scale: float = param(1.0, gt=0, le=3, doc="scale of C_CE1, C_CE2 (sensitivity studies)")
    sigma0: float = param(
        0.0, unit="MPa", ge=0, doc="maximal active stress; 0: the table value (data/muscle_law.csv)"
    )


@dataclass(frozen=True)
class ContactConfig:
    """Frictionless compression-only penalty contact of the facet cartilage."""

    enabled: bool = param(True)
    penalty: float = param(50.0, unit="N/mm^3", gt=0, doc="contact pressure per penetration")
    search_radius: float = param(0.0, unit="mm", ge=0, doc="0: 2.5 x the cartilage element size")
    max_gap: float = param(3.0, unit="mm", gt=0, doc="slave nodes farther away are ignored")


@dataclass(frozen=True)
class OutputConfig:
    """Where and what to write."""

    directory: str = param("results/standing")
    xdmf: bool = param(True, doc="3D fields every step")
    plots: bool = param(True)
    checkpoint: bool = param(True, doc="checkpoint.npz of the last accepted step")
    idp_radius: float = param(3.0, unit="mm", gt=0, doc="radius of the NP-centre average")
    render: bool = param(True, doc="PNG render of the deformed spine's pressure (needs pyvista)")


@dataclass(frozen=True)
class SpineConfig:
    """The whole configuration of a spine simulation."""

    simulation: str = param("standing", choices=SIMULATIONS)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    materials: MaterialsConfig = field(default_factory=MaterialsConfig)
    osmotic: OsmoticConfig = field(default_factory=OsmoticConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    muscles: MusclesConfig = field(default_factory=MusclesConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    time: TimeConfig = field(
        default_factory=lambda: TimeConfig(
            dt_initial=10.0, dt_max=3600.0, dt_min=1e-2, newton_fast=6, newton_slow=10
        )
    )
    solver: SolverConfig = field(default_factory=SolverConfig)
    output: OutputConfig = field(default_factory=OutputConfig)


def config_path(name: str) -> Path:
    """The packaged protocol file of simulation ``name``."""
    if name not in SIMULATIONS:
        raise ConfigError(f"simulation = {name!r}: expected one of {', '.join(SIMULATIONS)}")
    return Path(str(resources.files("spine_fenicsx").joinpath("configs", f"{name}.toml")))


def load_config(
    name: str, path: str | Path | None = None, overrides: dict | None = None
) -> SpineConfig:
    """The packaged ``configs/<name>.toml``, the user file ``path`` over it, then ``overrides``.

    A user file overrides only the fields it names (an empty file gives the packaged protocol).

    Raises:
        ConfigError: naming the field, the value and the allowed range.
    """
    data = load_toml(config_path(name))
    if path is not None:
        data = merge(data, load_toml(path))
    if overrides:
        data = merge(data, overrides)
    return _from_data(name, data)


def quick_overrides(name: str) -> dict:
    """A shortened protocol for smoke runs and tests (30 min rest instead of 8 h)."""
    out: dict[str, Any] = {"time": {"dt_initial": 10.0}, "protocol": {"dt_max_ramp": 30.0}}
    if name == "night-rest":
        out["protocol"]["rest_time"] = 1800.0
        out["time"]["dt_max"] = 900.0
    if name == "rom":  # 5 N*m in two steps
        out = {"protocol": {"moment": 5.0, "moment_steps": 2, "ramp_time": 6.666666666666667,
                            "dt_max_ramp": 3.3333333333333335}}
    return out


def preallocate(A: PETSc.Mat, blocks: list[np.ndarray], form: Any, bcs: list) -> None:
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


# -- the model ------------------------------------------------------------------------------------
def _tags(sm: SpineMesh, names: list[str]) -> tuple[int, ...]:
    missing = [n for n in names if n not in sm.tags]
    if missing:
        raise ConfigError(f"the spine mesh has no physical group(s) {missing}")
    return tuple(sm.cell_tag(n) for n in names)


def _body(v: str) -> list[str]:
    return [f"{v}_cancellous", f"{v}_cortical", f"{v}_endplate_sup", f"{v}_endplate_inf"]


class SpineModel:
    """The L3-S1 model: PoroModel + line elements + contact + gravity loads (a ``Steppable``).

    Args:
        cfg: the configuration.
        comm: MPI communicator.
        spine_mesh: a prebuilt mesh (tests reuse one); default built from ``cfg.mesh``.
    """

    def __init__(
        self,
        cfg: SpineConfig,
        comm: MPI.Comm = MPI.COMM_WORLD,
        spine_mesh: SpineMesh | None = None,
    ) -> None:
        self.cfg = cfg
        self.comm = comm
        t0 = time.perf_counter()
        self.sm = spine_mesh or build_spine_mesh(cfg.mesh.spec(), comm=comm)
        self.mesh_time = time.perf_counter() - t0
        sm = self.sm
        mesh = sm.mesh
        m = cfg.materials
        af_tags = list(_tags(sm, [f"{d}_AF" for d in DISCS]))
        a1, a2 = interpolate_annulus_fibres(sm.params, mesh, sm.cell_tags, af_tags, degree=0)
        self.fibres = (a1, a2)
        cart = [f"facet_cartilage_{d}_{s}_{k}" for d in DISCS for s in "LR" for k in ("SAP", "IAP")]
        regions = [
            Region("nucleus_pulposus", _tags(sm, [f"{d}_NP" for d in DISCS]), m.nucleus_pulposus),
            Region("annulus_fibrosus", tuple(af_tags), m.annulus_fibrosus, fibres=[a1, a2]),
            Region(
                "cartilage_endplate",
                _tags(sm, [f"{d}_CEP_{e}" for d in DISCS for e in ("sup", "inf")]),
                m.cartilage_endplate,
            ),
            Region("cortical", _tags(sm, [f"{v}_cortical" for v in VERTEBRAE]), BONE["cortical"]),
            Region(
                "cancellous",
                _tags(sm, [f"{v}_cancellous" for v in VERTEBRAE] + ["S1_bone"]),
                BONE["cancellous"],
            ),
            Region(
                "bony_endplate",
                _tags(sm, [f"{v}_endplate_{e}" for v in VERTEBRAE for e in ("sup", "inf")]),
                BONE["bony_endplate"],
            ),
            Region("posterior", _tags(sm, [f"{v}_posterior" for v in VERTEBRAE]), BONE["posterior"]),
            Region("facet_cartilage", _tags(sm, cart), m.facet_cartilage),
        ]
        self.model = PoroModel(
            mesh,
            sm.cell_tags,
            sm.facet_tags,
            regions,
            cfg.osmotic,
            quadrature_degree=cfg.solver.quadrature_degree,
        )
        md = self.model
        # Fixed: S1 endplate (lower face of the L5/S1 disc), S1 base, S1 upper facets (docs/model.md §4.3).
        for name in ("S1_endplate", "S1_fixed", "S1_facets_fixed"):
            md.fix_displacement(sm.facet_tag(name))
        # Drainage: outer annulus and CEP-bone interfaces (docs/model.md §4).
        for d in DISCS:
            for name in (f"{d}_AF_outer", f"{d}_CEP_bone_sup", f"{d}_CEP_bone_inf"):
                md.drain(sm.facet_tag(name))
        osm = cfg.osmotic
        if osm.switch == "ramp" and osm.ramp_time > 0:
            md.add_time_function(md.osmotic_scale, lambda t: min(t / osm.ramp_time, 1.0))
        self.nodes = displacement_nodes(md.W, u_sub=0)
        self._attachments: dict[str, PointAttachment] = {}
        self.fascicles: LineElements | None = None
        self.ligaments: LineElements | None = None
        self.fascicle_info: list[dict[str, str]] = []
        self.contacts: dict[str, PenaltyContact] = {}
        self._build_lines()
        if cfg.contact.enabled:
            self._build_contact()
        self._build_loads()
        md.build(prefix=cfg.solver.prefix, petsc_options=cfg.solver.petsc)
        assert md.problem is not None
        blocks = [b for c in md.contributions if hasattr(c, "coupled_dofs") for b in c.coupled_dofs()]
        pb = md.problem
        # the form's structure: one assembly (dolfinx's create_matrix only preallocates)
        dolfinx.fem.petsc.assemble_matrix(pb.A, pb._J, pb.bcs, diag=1.0)
        preallocate(pb.A, blocks, pb._J, pb.bcs)
        self.dofs = md.W.dofmap.index_map.size_global * md.W.dofmap.index_map_bs
        self.cells = mesh.topology.index_map(3).size_global
        self._t = 0.0
        self._build_kinematics()
        self._measures()

    # -- set-up helpers ----------------------------------------------------------------------
    def centroid(self, tags: tuple[int, ...]) -> np.ndarray:
        """Volume centroid of the cells with ``tags`` (reference configuration, mm)."""
        md = self.model
        X = ufl.SpatialCoordinate(md.mesh)
        dx = md.dx(tags)
        vol = md.integrate(ufl.as_ufl(1.0), dx)
        return np.array([md.integrate(X[i], dx) / vol for i in range(3)])

    def _body_nodes(self, v: str) -> tuple[np.ndarray, np.ndarray]:
        """Global dofs (n, 3) and coordinates (n, 3) of the nodes of vertebral body v (all ranks)."""
        nodes: DisplacementNodes = self.nodes
        cells = np.concatenate([self.sm.cell_tags.find(t) for t in _tags(self.sm, _body(v))])
        vdofs = dolfinx.fem.locate_dofs_topological(nodes.space, 3, cells.astype(np.int32))
        rows = nodes.node_of_collapsed[vdofs]
        rows = np.unique(rows[rows >= 0])
        dofs, coords = _allgather_rows(self.comm, nodes.glob[rows], nodes.coords[rows])
        order = np.lexsort(np.round(coords, 9).T[::-1])
        return dofs[order], coords[order]

    def _carried(self, v: str, point: np.ndarray, name: str, grid: int = 0) -> PointAttachment:
        """A point carried by vertebral body v: affine (rigid) fit of its nodes' motion.

        ``grid`` > 0 uses only the body nodes nearest to a grid x grid x grid lattice in the
        body's bounding box (a small dense Jacobian block for line elements); 0 uses all nodes.
        """
        dofs, coords = self._body_nodes(v)
        if grid:
            lo, hi = coords.min(axis=0), coords.max(axis=0)
            c, h = 0.5 * (lo + hi), 0.35 * (hi - lo)
            s = np.linspace(-1.0, 1.0, grid)
            targets = np.array([c + h * np.array([a, b, e]) for a in s for b in s for e in s])
            pick = sorted(
                {int(np.argmin(np.linalg.norm(coords - tp, axis=1))) for tp in targets}
            )
            dofs, coords = dofs[pick], coords[pick]
        w = affine_fit_weights(coords, point)
        return PointAttachment(np.asarray(point, float).reshape(3), dofs, w, name)

    def attachment(self, landmark: str) -> PointAttachment:
        """The attachment of a landmark (cached): fixed, carried by L3, or a bone-surface patch."""
        if landmark in self._attachments:
            return self._attachments[landmark]
        lm = self.sm.landmark(landmark)
        X = [float(v) for v in lm.xyz]
        att: PointAttachment
        if lm.support == "fixed" or lm.level == "S1":
            # pelvis, femur and sacrum are fixed (docs/model.md §3.2, §6.1); S1 is fixed bone here.
            att = fixed_attachment(X, landmark)
        elif lm.support == "rigid_L3":
            att = self._carried("L3", np.array(X), landmark, grid=self.cfg.muscles.carried_grid)
        else:
            facets = self.sm.facet_tags.find(self.sm.facet_tag(lm.support))
            r = self.cfg.muscles.patch_radius
            while True:
                sel = facets_within(self.sm.mesh, facets, X, r)
                if self.comm.allreduce(len(sel)) > 0:
                    break
                r *= 1.5
                if r > 50.0:
                    raise ConfigError(f"landmark {landmark!r}: no {lm.support} facet within 50 mm")
            att = patch_attachment(
                self.model.W, sel, X, u_sub=0, nodes=self.nodes, name=landmark
            )
        self._attachments[landmark] = att
        return att

    def _group_constants(self, group: str):
        """Fascicle constants of a group with the sensitivity factors of the config applied."""
        import dataclasses

        mc = self.cfg.muscles
        gc = load_group_constants(group)
        return dataclasses.replace(
            gc,
            C_CE1=gc.C_CE1 * mc.cce_scale,
            C_CE2=gc.C_CE2 * mc.cce_scale,
            sigma0=mc.sigma0 if mc.sigma0 > 0 else gc.sigma0,
        )

    def _build_lines(self) -> None:
        mc = self.cfg.muscles
        md = self.model
        if mc.fascicles:
            fas = self.sm.fascicles()
            ends_a = [self.attachment(f.caudal) for f, _, _ in fas]
            ends_b = [self.attachment(f.cranial) for f, _, _ in fas]
            law = FascicleForce([self._group_constants(f.group) for f, _, _ in fas],
                                [f.area for f, _, _ in fas])
            self.fascicles = LineElements(
                self.comm, ends_a, ends_b, law, names=[f.name for f, _, _ in fas]
            )
            for f, _, _ in fas:
                lv = [self.sm.landmark(n).level for n in (f.cranial, f.caudal)]
                vert = next((x for x in lv if x in VERTEBRAE), "")
                self.fascicle_info.append(
                    {"name": f.name, "group": f.group, "side": f.side, "vertebra": vert}
                )
            md.contributions.append(self.fascicles)
        if mc.ligaments:
            laws = load_ligament_laws()
            ligs = self.sm.ligaments()
            self.ligaments = LineElements(
                self.comm,
                [self.attachment(r["cranial"]) for r, _, _ in ligs],
                [self.attachment(r["caudal"]) for r, _, _ in ligs],
                LigamentForce([laws[r["ligament"]] for r, _, _ in ligs],
                              line_areas([r for r, _, _ in ligs], laws)),
                names=[r["name"] for r, _, _ in ligs],
            )
            md.contributions.append(self.ligaments)

    def _surface_points(self, tag: int) -> np.ndarray:
        facets = self.sm.facet_tags.find(tag)
        mid = dolfinx.mesh.compute_midpoints(self.sm.mesh, 2, facets.astype(np.int32))
        return np.concatenate(self.comm.allgather(mid), axis=0)

    def _build_contact(self) -> None:
        cc = self.cfg.contact
        h = float(self.sm.report.get("element_sizes_mm", {}).get("cartilage", 2.0))
        radius = cc.search_radius if cc.search_radius > 0 else 2.5 * h
        for d in DISCS:
            for s in "LR":
                master = self.sm.facet_tag(f"facet_contact_{d}_{s}_SAP")
                slave = self.sm.facet_tag(f"facet_contact_{d}_{s}_IAP")
                pm, ps = self._surface_points(master), self._surface_points(slave)
                cm = pm.mean(axis=0)
                _, _, vt = np.linalg.svd(pm - cm)
                n = vt[-1] * np.sign(vt[-1] @ (ps.mean(axis=0) - cm))
                c = facet_contact(
                    self.model.W,
                    self.sm.facet_tags.find(slave),
                    self.sm.facet_tags.find(master),
                    n,
                    cc.penalty,
                    search_radius=radius,
                    u_sub=0,
                    nodes=self.nodes,
                    max_gap=cc.max_gap,
                )
                self.contacts[f"{d}_{s}"] = c
                self.model.contributions.append(c)

    def _build_loads(self) -> None:
        p = self.cfg.protocol
        self.t_start = 0.0
        self.loads = gravity_loads()
        atts, forces, names = [], [], []
        self.load_points: dict[str, np.ndarray] = {}
        for gl in self.loads:
            v = LOAD_VERTEBRA[gl.level]
            vc = self.centroid(_tags(self.sm, _body(v)))
            X = vc + np.array([0.0, gl.anterior_offset_mm, 0.0])  # y anterior (global frame)
            self.load_points[gl.level] = X
            atts.append(self._carried(v, X, f"gravity_{gl.level}"))
            forces.append([0.0, 0.0, -p.load_scale * gl.force_N])  # vertical, -z (caudal)
            names.append(gl.level)
        self.gravity = DeadPointForces(self.comm, atts, forces, self.load_factor, names)
        if p.gravity:
            self.model.contributions.append(self.gravity)
        self.moment_load: DeadPointForces | None = None
        if p.moment_case != "none":
            self.moment_load = self._pure_moment(p.moment_case, p.moment)
            self.model.contributions.append(self.moment_load)

    def _pure_moment(self, case: str, moment_Nm: float) -> DeadPointForces:
        """A pure moment on L3: a force couple on two points of a rigid coupling of its body.

        The points X = c ± (d/2) n (c the body centroid, n ⟂ the moment axis e, d = COUPLE_ARM)
        carry the dead forces ±(M/d) e × n, whose moment is d n × (M/d) e × n = M e and whose
        resultant is zero. The couplings are affine fits of all the L3 body nodes, so the nodal
        forces also sum to zero force and to the moment M e (docs/model.md §6.2). Dead forces keep
        their direction: the moment about e falls as cos θ with the rotation θ in its plane
        (1 - cos 10° = 1.5 %).
        """
        e = np.array(MOMENT_CASES[case], dtype=float)
        n = np.array([0.0, 0.0, 1.0]) if abs(e[2]) < 0.5 else np.array([0.0, 1.0, 0.0])
        c = self.centroid(_tags(self.sm, _body("L3")))
        F = 1000.0 * moment_Nm / COUPLE_ARM * np.cross(e, n)  # N (moment in N*mm)
        atts = [self._carried("L3", c + 0.5 * COUPLE_ARM * sg * n, f"moment_{case}_{k}")
                for k, sg in (("a", 1.0), ("b", -1.0))]
        self.moment_axis = e
        return DeadPointForces(self.comm, atts, [F.tolist(), (-F).tolist()], self.load_factor,
                               ["a", "b"])

    def moment_now(self) -> float:
        """Magnitude of the applied pure moment (N*m) at the current load factor."""
        return self.cfg.protocol.moment * self.load_factor(self._t) if self.moment_load else 0.0

    # -- protocol -----------------------------------------------------------------------------
    @property
    def t_load(self) -> float:
        """Start of the load ramp (end of the rest)."""
        return self.t_start + self.cfg.protocol.rest_time

    @property
    def t_ramp_end(self) -> float:
        """End of the load ramp."""
        return self.t_load + (self.cfg.protocol.ramp_time if self.cfg.protocol.loaded else 0.0)

    @property
    def t_end(self) -> float:
        """End of the protocol."""
        p = self.cfg.protocol
        return self.t_ramp_end + (p.hold_time if p.loaded else 0.0)

    def load_factor(self, t: float) -> float:
        """Load factor at t (gravity and moment): 0 during the rest, linear over the ramp, then 1."""
        p = self.cfg.protocol
        if not p.loaded:
            return 0.0
        return min(max((t - self.t_load) / p.ramp_time, 0.0), 1.0)

    def phase(self, t: float) -> str:
        """Name of the protocol phase containing t."""
        if t <= self.t_load + 1e-9 and self.cfg.protocol.rest_time > 0:
            return "rest"
        return "ramp" if t <= self.t_ramp_end + 1e-9 else "hold"

    # -- Steppable -----------------------------------------------------------------------------
    @property
    def load_milestones(self) -> list[float]:
        """Times a step must end at: the ends of the rest and of the ramp, each moment step."""
        p = self.cfg.protocol
        marks = [self.t_load, self.t_ramp_end]
        if p.moment_case != "none":
            marks += [self.t_load + k * p.ramp_time / p.moment_steps
                      for k in range(1, p.moment_steps)]
        return sorted(marks)

    def set_time(self, t: float, dt: float) -> None:  # noqa: D102
        self._t = t
        self.model.set_time(t, dt)
        self.gravity.set_time(t)
        if self.moment_load is not None:
            self.moment_load.set_time(t)

    def solve_step(self) -> SolveRecord:  # noqa: D102
        try:
            return self.model.solve_step()
        except FloatingPointError as e:  # a line element of zero length
            return SolveRecord(False, -4, "DIVERGED_FNORM_NAN", 0, message=str(e))

    def check_state(self) -> StepCheck:  # noqa: D102
        return self.model.check_state()

    def commit(self) -> None:  # noqa: D102
        self.model.commit()

    def restore(self) -> None:  # noqa: D102
        self.model.restore()

    # -- measurements ---------------------------------------------------------------------------
    def _measures(self) -> None:
        md = self.model
        sm = self.sm
        self.np_centre = {d: self.centroid(_tags(sm, [f"{d}_NP"])) for d in DISCS}
        self.total_pressure_expr = md.hydrostatic_pressure_expr("nucleus_pulposus")
        self.dpi_expr = md.osmotic_pressure_expr("nucleus_pulposus")
        self.disc_axis: dict[str, np.ndarray] = {}
        for d in DISCS:
            a = self._surface_points(sm.facet_tag(f"{d}_CEP_bone_sup")).mean(axis=0)
            b = self._surface_points(sm.facet_tag(f"{d}_CEP_bone_inf")).mean(axis=0)
            self.disc_axis[d] = (a - b) / np.linalg.norm(a - b)
        J = md.jacobian_expr()
        self._vol_forms = {}
        for d in DISCS:
            disc = _tags(sm, [f"{d}_NP", f"{d}_AF", f"{d}_CEP_sup", f"{d}_CEP_inf"])
            self._vol_forms[d] = dolfinx.fem.form((J - 1) * md.dx(disc))
            self._vol_forms[f"{d}_NP"] = dolfinx.fem.form((J - 1) * md.dx(_tags(sm, [f"{d}_NP"])))

    def _assemble(self, form: Any) -> float:
        return self.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)

    def measure(self) -> dict[str, float]:
        """Quantities of interest of the current state (collective)."""
        md = self.model
        r = self.cfg.output.idp_radius
        out: dict[str, float] = {}
        for d in DISCS:
            c = [float(v) for v in self.np_centre[d]]
            # IDP as the paper reports it: the pore pressure p at the NP centre (docs/model.md
            # §7.1); the total hydrostatic pressure p + Δπ - tr(σ_s)/3 under its own name.
            out[f"idp_{d}_MPa"] = md.ball_average(md.p, "nucleus_pulposus", c, r)
            out[f"total_pressure_{d}_MPa"] = md.ball_average(
                self.total_pressure_expr, "nucleus_pulposus", c, r
            )
            out[f"dpi_{d}_MPa"] = md.ball_average(self.dpi_expr, "nucleus_pulposus", c, r)
            n = ufl.as_vector([float(v) for v in self.disc_axis[d]])
            un = ufl.dot(md.u, n)
            out[f"height_{d}_mm"] = md.facet_mean(
                un, self.sm.facet_tag(f"{d}_CEP_bone_sup")
            ) - md.facet_mean(un, self.sm.facet_tag(f"{d}_CEP_bone_inf"))
            out[f"fluid_{d}_mm3"] = self._assemble(self._vol_forms[d])
            out[f"fluid_np_{d}_mm3"] = self._assemble(self._vol_forms[f"{d}_NP"])
        x = md.w.x.petsc_vec
        if self.fascicles is not None:
            st = self.fascicles.evaluate(x)
            for v in VERTEBRAE:
                sel = [i for i, f in enumerate(self.fascicle_info) if f["vertebra"] == v]
                out[f"muscle_{v}_N"] = float(np.sum(st["force"][sel]))
                out[f"active_{v}_N"] = float(np.sum(st["force_active"][sel]))
                for side in ("L", "R"):
                    ss = [i for i in sel if self.fascicle_info[i]["side"] == side]
                    out[f"muscle_{v}_{side}_N"] = float(np.sum(st["force"][ss]))
        for k, pc in self.contacts.items():
            out[f"contact_{k}_N"] = pc.total_force(x)
        if self.moment_load is not None:
            out["moment_Nm"] = self.moment_now()
        out.update(self.kinematics(x))
        return out

    def _build_kinematics(self) -> None:
        """The vertebral-body nodes whose rigid fit gives each vertebra's motion."""
        self._kin_X: dict[str, np.ndarray] = {}
        atts = []
        for v in VERTEBRAE:
            dofs, coords = self._body_nodes(v)
            self._kin_X[v] = coords
            atts.append(PointAttachment(np.zeros(3), dofs, np.full(len(dofs), 1.0 / len(dofs)), v))
        self._kin = GatheredDofs(self.comm, atts)
        self.body_centre = {v: self._kin_X[v].mean(axis=0) for v in VERTEBRAE}

    def kinematics(self, x: PETSc.Vec) -> dict[str, float]:
        """Intervertebral rotations (deg) and translations (mm) per level (collective)."""
        vals = self._kin.values(x)
        fits = {}
        for i, v in enumerate(VERTEBRAE):
            X = self._kin_X[v]
            fits[v] = rigid_fit(X, X + vals[self._kin.index[i]])
        return level_kinematics(fits, self.body_centre, KINEMATIC_LEVELS)

    def fascicle_rows(self) -> list[dict[str, Any]]:
        """One row per fascicle: name, group, side, vertebra, length, strain, forces (N)."""
        if self.fascicles is None:
            return []
        rows = self.fascicles.results(self.model.w.x.petsc_vec)
        keep = ("rest_length", "length", "strain", "zeta", "force", "force_active",
                "force_passive", "force_matrix")
        return [{**info, **{k: row[k] for k in keep}}
                for info, row in zip(self.fascicle_info, rows, strict=True)]


# -- running ----------------------------------------------------------------------------------------
class SpineSimulation:
    """Run one protocol of :class:`SpineModel`, writing the run folder as it goes.

    Args:
        cfg: the configuration.
        comm: MPI communicator.
        spine_mesh: optional prebuilt mesh.
    """

    def __init__(
        self,
        cfg: SpineConfig,
        comm: MPI.Comm = MPI.COMM_WORLD,
        spine_mesh: SpineMesh | None = None,
        resume: bool = False,
    ) -> None:
        self.cfg = cfg
        self.comm = comm
        #: Continue the run folder's own checkpoint (an interrupted run) instead of starting anew.
        self.resume = resume
        self.restart: ckpt.Checkpoint | None = None
        if cfg.protocol.restart_from:
            # Fail before meshing if the checkpoint is missing.
            ckpt.require(cfg.protocol.restart_from, comm)
        self.spine = SpineModel(cfg, comm, spine_mesh)
        self.mesh_hash = mesh_hash(self.spine.sm.mesh)
        if cfg.protocol.restart_from:
            self.restart = ckpt.read(
                cfg.protocol.restart_from, self.spine.model, self.mesh_hash, comm
            )
            self.spine.t_start = self.restart.t

    def schedule(self) -> drv.Schedule:
        """The protocol's time span, milestones, phases and the ramp's dt_max."""
        sp, p = self.spine, self.cfg.protocol
        return drv.Schedule(
            t_start=sp.t_start,
            t_end=sp.t_end,
            milestones=sp.load_milestones,
            phase_of=sp.phase,
            dt_max_of=drv.dt_max_schedule(
                self.cfg.time.dt_max, [(sp.t_load, sp.t_ramp_end, p.dt_max_ramp)]
            ),
        )

    def run(
        self, out: str | Path | None = None, signals: drv.StopSignals | None = None
    ) -> RunResult:
        """Run the protocol; return the stepper's result (completed or stopped, with why).

        Args:
            out: the run folder (default ``output.directory``).
            signals: stop cleanly on SIGINT/SIGTERM (see :class:`~.driver.StopSignals`).
        """
        cfg = self.cfg
        comm = self.comm
        sp = self.spine
        md = sp.model
        folder = RunFolder(out or cfg.output.directory, comm)
        self.folder = folder
        resumed = self._resume_state(folder) if self.resume else None
        suffix = f"-resume-{resumed.step}" if resumed else ""
        folder.write_config(cfg)
        folder.write_provenance(
            filename=f"provenance{suffix}.json",
            resumed_at_step=resumed.step if resumed else None,
            simulation=cfg.simulation,
            mesh_hash=self.mesh_hash,
            mesh_level=sp.sm.level,
            mesh_cells=sp.cells,
            dofs=sp.dofs,
            petsc_options=md.problem.options if md.problem else {},
            restart_from=cfg.protocol.restart_from,
        )
        cols = ["step", "t_s", "phase", "dt_s", "newton_its", "residual", "load_factor"]
        cols += list(sp.measure().keys()) + ["min_J", "wall_s"]
        fcols = ["step", "t_s", "name", "group", "side", "vertebra", "rest_length", "length",
                 "strain", "zeta", "force", "force_active", "force_passive", "force_matrix"]
        hist = rs.open_history(folder.path / "history.csv", cols, comm, resumed)
        fhist = rs.open_history(folder.path / "fascicles.csv", fcols, comm, resumed)
        self.fascicle_history: list[dict[str, Any]] = list(fhist.rows)
        writer = None
        lines = [s for s in (sp.fascicles, sp.ligaments) if s is not None]
        # A resumed run continues its XDMF series in new files (fields-resume-<step>.xdmf).
        lwriter = (
            LineMeshWriter(comm, lines, folder.path / f"lines{suffix}.xdmf") if lines else None
        )
        if cfg.output.xdmf:
            writer = self._field_writer(folder.path / f"fields{suffix}.xdmf")
        log0(
            comm,
            f"{cfg.simulation}: mesh {sp.sm.level}, {sp.cells} cells, {sp.dofs} dofs, "
            f"{len(sp.fascicle_info)} fascicles, "
            f"{sp.ligaments.n if sp.ligaments else 0} ligament lines, "
            f"{len(sp.contacts)} contact pairs, {comm.size} rank(s), "
            f"meshed in {sp.mesh_time:.1f} s -> {folder.path}",
        )
        if resumed is not None:
            log0(comm, f"{len(hist.rows)} history rows kept")
        wall0 = time.perf_counter()

        def record(t: float, info: StepInfo | None) -> None:
            q = sp.measure()
            chk = md.check_state()
            row: dict[str, Any] = {
                "step": info.index if info else 0,
                "t_s": t,
                "phase": sp.phase(t) if info else "initial",
                "dt_s": info.dt if info else 0.0,
                "newton_its": info.iterations if info else 0,
                "residual": info.residual if info else 0.0,
                "load_factor": sp.load_factor(t),
                "min_J": chk.min_J,
                "wall_s": time.perf_counter() - wall0,
                **q,
            }
            hist.append(row)
            for fr in sp.fascicle_rows():
                r2 = {"step": row["step"], "t_s": t, **fr}
                fhist.append(r2)
                self.fascicle_history.append(r2)
            if lwriter is not None:
                lwriter.write(t, md.w.x.petsc_vec)
            if writer is not None:
                writer.write(t, md.w.sub(0).collapse(), md.w.sub(1).collapse())
            if info is not None:
                idp = " ".join(f"{d} {q[f'idp_{d}_MPa']:+.4f}" for d in DISCS)
                mom = (f"  M {q['moment_Nm']:.2f} N*m, L3/S1 rot "
                       f"{_main_rotation(q, cfg.protocol.moment_case, 'L3S1'):+.2f} deg"
                       if "moment_Nm" in q else "")
                log0(
                    comm,
                    f"  [{info.phase:4s}] step {info.index:3d} t = {t:9.2f} s dt = {info.dt:8.3g} s"
                    f"  Newton {info.iterations:2d}  IDP (MPa) {idp}{mom}  "
                    f"({info.wall_time:.1f} s)",
                )

        def initial_row() -> None:
            # Row 0: the initial state (the reference, or the restart state), before the Donnan
            # switch-on when starting from the reference.
            scale = float(md.osmotic_scale.value)
            if self.restart is None:
                md.osmotic_scale.value = 0.0
            record(sp.t_start, None)
            md.osmotic_scale.value = scale

        def checkpoint(info: StepInfo) -> None:
            if cfg.output.checkpoint:
                ckpt.write(folder.path, md, info.t, info.index, self.mesh_hash, comm,
                           dt=info.next_dt)

        dt_first = None
        if self.restart is not None and self.restart.dt > 0:
            dt_first = min(cfg.time.dt_initial, self.restart.dt)
        result, wall = drv.run_loop(
            comm=comm,
            folder=folder,
            model=sp,
            time_cfg=cfg.time,
            schedule=self.schedule(),
            record=record,
            initial_row=initial_row,
            checkpoint=checkpoint,
            signals=signals,
            resumed=resumed,
            dt_first=dt_first,
            history_steps=lambda k: [drv.row_step(r) for r in hist.rows if 1 <= r["step"] <= k],
            close=[hist, fhist, writer, lwriter],
        )
        self.history = hist
        self.result = result
        summary = self.summary(hist, result, wall)
        folder.write_json("summary.json", summary)
        drv.finish(comm, folder, result, wall)
        if cfg.output.plots and comm.rank == 0:
            from spine_fenicsx.simulations import spine_plots

            spine_plots.plot_all(self, folder.path)
        if cfg.output.render:
            self.render(folder.path / "pressure_render.png")
        return result

    def render(self, path: Path) -> Path | None:
        """Mid-sagittal cut of the deformed spine, discs coloured by total pressure (collective)."""
        from spine_fenicsx.plots import render_cut

        sp, md = self.spine, self.spine.model
        parts = [(md.hydrostatic_pressure_expr(r), md.region_cells(r)) for r in DISC_TISSUES]
        n = sp.sm.mesh.topology.index_map(3).size_local
        bone = np.setdiff1d(np.arange(n, dtype=np.int32), md.region_cells(*DISC_TISSUES))
        t = self.history.rows[-1]["t_s"]
        return render_cut(
            md, parts, bone, path,
            f"{self.cfg.simulation}, t = {t / 3600:.2f} h: total pressure in the discs, "
            "mid-sagittal cut (anterior right)",
        )

    def _field_writer(self, path: Path) -> FieldWriter:
        """XDMF of u, p (P1) and cell fields.

        J everywhere; Delta pi and the total pressure in the disc tissues; the annulus fibre
        stretch of both families; region tags.
        """
        sp, md = self.spine, self.spine.model
        writer = FieldWriter(path, sp.sm.mesh, sp.sm.cell_tags)
        writer.add_cell_field("J", md.jacobian_expr())
        for reg in DISC_TISSUES:
            # Delta pi and the total hydrostatic pressure with each disc tissue's own law.
            cells = md.region_cells(reg)
            writer.add_cell_field("osmotic_pressure", md.osmotic_pressure_expr(reg), cells)
            writer.add_cell_field("total_pressure", md.hydrostatic_pressure_expr(reg), cells)
        af = md.region_cells("annulus_fibrosus")
        for i in range(len(md.laws["annulus_fibrosus"].fibres)):
            writer.add_cell_field(
                f"fibre_stretch_{i + 1}", md.fibre_stretch_expr("annulus_fibrosus", i), af
            )
        return writer

    def _resume_state(self, folder: RunFolder) -> drv.Resumed:
        """Restore the folder's own checkpoint; refuse a folder run with another configuration."""
        rs.check_resume_config(folder.path, self.cfg, self.comm, RESUME_FREE)
        c = ckpt.read(folder.path, self.spine.model, self.mesh_hash, self.comm)
        if not c.dt > 0:
            raise ckpt.CheckpointError(f"cannot resume: {c.path} has no step size (dt = {c.dt})")
        return drv.Resumed(c.t, c.step, c.dt)

    def summary(self, hist: CSVHistory, result: RunResult, wall: float) -> dict[str, Any]:
        """The summary.json content: inputs, mesh size, end values per level, muscle forces."""
        sp = self.spine
        rows = hist.rows
        last, first = rows[-1], rows[0]
        levels: dict[str, Any] = {}
        for d in DISCS:
            levels[d] = {
                "idp_MPa": last[f"idp_{d}_MPa"],
                "total_pressure_MPa": last[f"total_pressure_{d}_MPa"],
                "dpi_MPa": last[f"dpi_{d}_MPa"],
                "idp_initial_MPa": first[f"idp_{d}_MPa"],
                "height_change_mm": last[f"height_{d}_mm"],
                "fluid_volume_change_mm3": last[f"fluid_{d}_mm3"],
                "np_fluid_volume_change_mm3": last[f"fluid_np_{d}_mm3"],
            }
        muscles: dict[str, Any] = {}
        if sp.fascicles is not None:
            for v in VERTEBRAE:
                muscles[v] = {"force_N": last[f"muscle_{v}_N"], "active_N": last[f"active_{v}_N"],
                              "force_left_N": last[f"muscle_{v}_L_N"],
                              "force_right_N": last[f"muscle_{v}_R_N"]}
        frows = sp.fascicle_rows()
        groups: dict[str, dict[str, float]] = {}
        for r in frows:
            g = groups.setdefault(str(r["group"]), {"force_N": 0.0, "active_N": 0.0})
            g["force_N"] += float(r["force"])
            g["active_N"] += float(r["force_active"])
        return {
            "simulation": self.cfg.simulation,
            "completed": result.completed,
            "message": result.message,
            "inputs": to_dict(self.cfg),
            "mesh": {"level": sp.sm.level, "cells": sp.cells, "dofs": sp.dofs,
                     "hash": self.mesh_hash},
            "ranks": self.comm.size,
            "t_start_s": sp.t_start,
            "t_end_s": result.t_end,
            "steps": len(result.steps),
            "rejected_steps": result.rejected,
            "newton_iterations": result.newton_iterations,
            "newton_per_step": [s.iterations for s in result.steps],
            "wall_time_s": wall,
            "mesh_time_s": sp.mesh_time,
            "gravity_loads": [
                {"level": g.level, "force_N": g.force_N * self.cfg.protocol.load_scale,
                 "anterior_offset_mm": g.anterior_offset_mm,
                 "point_mm": sp.load_points[g.level].tolist(), "note": g.note}
                for g in sp.loads
            ] if self.cfg.protocol.gravity else [],
            "levels": levels,
            "muscle_force_per_vertebra": muscles,
            "muscle_force_per_group": groups,
            "fascicles": frows,
            "contact_force_N": {k[8:-2]: v for k, v in last.items() if k.startswith("contact_")},
            "min_J": float(np.min(hist.column("min_J"))),
        }


#: The porous (disc) regions of the spine model.
DISC_TISSUES = ("nucleus_pulposus", "annulus_fibrosus", "cartilage_endplate")
#: Config keys that may differ between an interrupted run and its resumption.
RESUME_FREE = frozenset({"time.max_steps", "time.max_wall_time", "output.directory"})


def _main_rotation(q: dict[str, Any], case: str, level: str) -> float:
    """The rotation of ``level`` in the plane of a moment load case (deg, sense of the case)."""
    from spine_fenicsx.simulations.rom import CASE_MOTION

    _, motion, sense = CASE_MOTION[case]
    return sense * float(q[f"rot_{motion}_{level}_deg"])


def resolve_config(
    name: str,
    config: str | None = None,
    mesh: str | None = None,
    out: str | None = None,
    quick: bool = False,
    max_steps: int | None = None,
    max_wall_time: float | None = None,
) -> SpineConfig:
    """The validated configuration of a ``run``: packaged protocol < user file < options.

    The packaged ``configs/<name>.toml`` is the base; a user ``config`` file overrides only the
    fields it names; then the command-line options. Raises ConfigError naming the field.
    """
    if name not in SIMULATIONS:
        raise ConfigError(f"simulation {name!r}: expected one of {', '.join(SIMULATIONS)}")
    overrides: dict[str, Any] = quick_overrides(name) if quick else {}
    if mesh:
        overrides["mesh"] = mesh_override(mesh)
    if out:
        overrides.setdefault("output", {})["directory"] = out
    if max_steps is not None:
        overrides.setdefault("time", {})["max_steps"] = max_steps
    if max_wall_time is not None:
        overrides.setdefault("time", {})["max_wall_time"] = max_wall_time
    data = load_toml(config_path(name))
    if config:  # the user's file overrides only the fields it names
        data = merge(data, load_toml(config))
    data = merge(data, overrides)
    rs.resolve_restart(data, out)
    return _from_data(name, data)


def run_simulation(
    name: str,
    config: str | None = None,
    mesh: str | None = None,
    out: str | None = None,
    quick: bool = False,
    comm: MPI.Comm = MPI.COMM_WORLD,
    resume: bool = False,
    max_steps: int | None = None,
    max_wall_time: float | None = None,
    overwrite: bool = False,
) -> int:
    """Run one of the spine simulations (the CLI entry point).

    Args:
        name: ``standing``, ``standing-no-muscles``, ``night-rest``, ``standing-after-rest``.
        config: a TOML file layered over the packaged ``configs/<name>.toml``.
        mesh: a mesh level name of the geometry or a size factor (e.g. ``"2.5"``).
        out: the run folder (default: ``output.directory`` of the config).
        quick: the shortened protocol of :func:`quick_overrides`.
        comm: MPI communicator.
        resume: continue the interrupted run in ``out`` from its own checkpoint (same
            configuration; completed steps are kept, the history continues).
        max_steps: interrupt after this many steps (``time.max_steps``; resumable).
        max_wall_time: interrupt after this many seconds (``time.max_wall_time``; resumable).
        overwrite: move a non-empty run folder aside (``DIR.old-<timestamp>``) and start anew.

    Returns:
        An exit code of :data:`~spine_fenicsx.simulations.driver.EXIT_CODES`; the message is
        printed on rank 0 to stderr.
    """
    import sys

    try:
        cfg = resolve_config(name, config, mesh, out, quick, max_steps, max_wall_time)
        folder = Path(cfg.output.directory)
        if resume:
            rs.require_resumable(folder, comm)
            rs.check_resume_config(folder, cfg, comm, RESUME_FREE)
            ckpt.check(folder, comm)
        if cfg.protocol.restart_from:
            ckpt.check(cfg.protocol.restart_from, comm)
        drv.open_run_folder(folder, comm, resume=resume, overwrite=overwrite)
    except ConfigError as e:
        if comm.rank == 0:
            print(f"spine-fenicsx run {name}: {e}", file=sys.stderr, flush=True)
        return drv.EXIT_INPUT
    signals = drv.StopSignals(comm, folder)
    try:
        with signals.installed():
            sim = SpineSimulation(cfg, comm, resume=resume)
            result = sim.run(signals=signals)
    except ConfigError as e:
        if comm.rank == 0:
            print(f"spine-fenicsx run {name}: {e}", file=sys.stderr, flush=True)
        return drv.EXIT_INPUT
    except KeyboardInterrupt:
        return drv.interrupted_in_setup(folder, comm, signals)
    finally:
        drv.release_lock(folder, comm)
    if comm.rank == 0:
        print(f"summary: {sim.folder.path / 'summary.json'}", flush=True)
    return drv.exit_code(result)


def mesh_override(mesh: str) -> dict[str, Any]:
    """The ``[mesh]`` table of a ``--mesh`` argument: a size factor ("2.5") or a level name."""
    try:
        sf = float(mesh)
    except ValueError:
        if mesh not in MESH_LEVELS:
            raise ConfigError(f"--mesh {mesh!r}: expected a level ({', '.join(MESH_LEVELS)}) or "
                              f"a size factor in [{SIZE_FACTOR_RANGE[0]:g}, "
                              f"{SIZE_FACTOR_RANGE[1]:g}]") from None
        return {"level": mesh}
    lo, hi = SIZE_FACTOR_RANGE
    if not lo <= sf <= hi:
        raise ConfigError(f"--mesh {mesh}: a size factor must lie in [{lo:g}, {hi:g}] (or give a "
                          f"level: {', '.join(MESH_LEVELS)})")
    return {"size_factor": sf}


def _from_data(name: str, data: dict) -> SpineConfig:
    """Validate a merged config dict (see :func:`load_config`)."""
    data = dict(data)
    data.setdefault("simulation", name)
    if data["simulation"] != name:
        raise ConfigError(
            f"simulation = {data['simulation']!r} in the config file, but {name!r} was asked for"
        )
    merge_disc_material_tables(data)
    return from_dict(SpineConfig, data)


__all__ = [
    "SIMULATIONS",
    "SpineConfig",
    "SpineModel",
    "SpineSimulation",
    "load_config",
    "quick_overrides",
    "run_simulation",
]
