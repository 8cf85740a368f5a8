"""An isolated L4/L5-like intervertebral disc between two bony plates, built with Gmsh (OCC).

Elliptic cross-section with the L4/L5 width and depth of data/anatomy_dimensions.md (54.0 x 39.0 mm,
Remus et al. 2021 geometry), nucleus = a concentric ellipse holding the tabulated nucleus area
fraction (0.49), cartilage endplates of 0.6 mm (Roberts et al. 1989, Spine 14:166: 0.5-1 mm) on
both faces, and anterior wedging: heights 16.0 / 13.3 / 10.6 mm anterior / mid / posterior. The
disc height is taken bone to bone (CEPs included). The disc is meshed flat with the mid height and
then mapped z -> z h(y)/h_mid, which keeps the mesh conforming. The plates are 4 mm of bone
(an assumption: "two stiff bony plates", their thickness does not matter when they are stiff).

The ellipse has area pi a b = 1654 mm^2 against the tabulated 1699 mm^2 (the real outline is
kidney-shaped); the nucleus is centred (an assumption: it sits slightly posterior in vivo).

Cell tags: 1 NP, 2 AF, 3 CEP (inferior), 4 CEP (superior), 5 plate (inferior), 6 plate (superior).
Facet tags: 10 bottom of the inferior plate (fixed), 11 top of the superior plate (loaded),
12 outer disc surface (annulus and endplate rims: drained), 13 / 14 inferior / superior CEP-bone
interfaces (drained).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spine_fenicsx import _compat  # noqa: F401

# isort: split

import dolfinx  # noqa: E402
import dolfinx.io  # noqa: E402
import gmsh  # noqa: E402
from mpi4py import MPI  # noqa: E402

from spine_fenicsx.config import param  # noqa: E402
from spine_fenicsx.partition import shared_facet_partitioner  # noqa: E402

NP, AF, CEP_INF, CEP_SUP, PLATE_INF, PLATE_SUP = 1, 2, 3, 4, 5, 6
FIXED, LOADED, OUTER, CEP_BONE_INF, CEP_BONE_SUP = 10, 11, 12, 13, 14
REGION_NAMES = {
    NP: "nucleus_pulposus",
    AF: "annulus_fibrosus",
    CEP_INF: "cep_inferior",
    CEP_SUP: "cep_superior",
    PLATE_INF: "plate_inferior",
    PLATE_SUP: "plate_superior",
}

#: Named mesh levels: element size factor (sizes nest: fine < default < coarse).
MESH_LEVELS = {"coarse": 1.5, "default": 1.0, "fine": 0.6, "finer": 0.4}


@dataclass(frozen=True)
class DiscGeometry:
    """Dimensions (mm) of the isolated disc; defaults L4/L5 of data/anatomy_dimensions.md."""

    width: float = param(54.0, unit="mm", gt=0, doc="lateral width (x)")
    depth: float = param(39.0, unit="mm", gt=0, doc="antero-posterior depth (y)")
    height_anterior: float = param(16.0, unit="mm", gt=0)
    height_mid: float = param(13.3, unit="mm", gt=0)
    height_posterior: float = param(10.6, unit="mm", gt=0)
    nucleus_area_fraction: float = param(0.49, gt=0, lt=1)
    cep_thickness: float = param(0.6, unit="mm", gt=0)
    plate_thickness: float = param(4.0, unit="mm", gt=0)
    element_size_disc: float = param(4.0, unit="mm", gt=0, doc="element size in the disc")
    element_size_bone: float = param(6.0, unit="mm", gt=0, doc="element size in the plates")

    def validate(self, prefix: str) -> None:  # noqa: D102
        from spine_fenicsx.config import ConfigError

        if 2 * self.cep_thickness >= min(self.height_posterior, self.height_anterior):
            raise ConfigError(
                f"{prefix}.cep_thickness = {self.cep_thickness} mm leaves no disc between the CEPs"
            )

    @property
    def nucleus_scale(self) -> float:
        """Ratio of nucleus to disc semi-axes (area fraction = scale^2)."""
        return math.sqrt(self.nucleus_area_fraction)

    @property
    def area(self) -> float:
        """Cross-sectional area of the disc (mm^2)."""
        return math.pi * self.width * self.depth / 4

    def height_at(self, y: np.ndarray) -> np.ndarray:
        """Disc height at antero-posterior position y (anterior = +y), linear wedge."""
        return self.height_mid + (self.height_anterior - self.height_posterior) * y / self.depth


@dataclass
class DiscMesh:
    """The mesh and its tags."""

    mesh: dolfinx.mesh.Mesh
    cell_tags: dolfinx.mesh.MeshTags
    facet_tags: dolfinx.mesh.MeshTags
    geometry: DiscGeometry
    n_cells: int


def build_disc_mesh(
    comm: MPI.Comm, geo: DiscGeometry | None = None, size_factor: float = 1.0
) -> DiscMesh:
    """Build, mesh (rank 0) and distribute the isolated disc."""
    geo = geo or DiscGeometry()
    if not size_factor > 0:
        raise ValueError(f"size_factor = {size_factor!r} must be > 0")
    a, b = geo.width / 2, geo.depth / 2
    H, tc, tp = geo.height_mid, geo.cep_thickness, geo.plate_thickness
    if comm.rank == 0:
        gmsh.initialize(interruptible=False)
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("disc")
        occ = gmsh.model.occ

        def slab(z0: float, dz: float, s: float = 1.0) -> int:
            d = occ.addDisk(0, 0, z0, a * s, b * s)
            out = occ.extrude([(2, d)], 0, 0, dz)
            return next(t for dim, t in out if dim == 3)

        z_disc = -H / 2 + tc
        vols = [
            slab(-H / 2 - tp, tp),
            slab(-H / 2, tc),
            slab(z_disc, H - 2 * tc),
            slab(z_disc, H - 2 * tc, geo.nucleus_scale),
            slab(H / 2 - tc, tc),
            slab(H / 2, tp),
        ]
        occ.fragment([(3, v) for v in vols], [])
        occ.synchronize()
        groups: dict[int, list[int]] = {k: [] for k in REGION_NAMES}
        for _, tag in gmsh.model.getEntities(3):
            x, y, z = occ.getCenterOfMass(3, tag)
            if z < -H / 2:
                groups[PLATE_INF].append(tag)
            elif z > H / 2:
                groups[PLATE_SUP].append(tag)
            elif z < -H / 2 + tc:
                groups[CEP_INF].append(tag)
            elif z > H / 2 - tc:
                groups[CEP_SUP].append(tag)
            else:
                # Both the nucleus and the annulus ring have their centre of mass on the axis:
                # tell them apart by their lateral extent.
                xmax = gmsh.model.getBoundingBox(3, tag)[3]
                groups[NP if xmax < a * (1 - 1e-3) else AF].append(tag)
        for k, tags in groups.items():
            gmsh.model.addPhysicalGroup(3, tags, k, name=REGION_NAMES[k])
        fgroups: dict[int, list[int]] = {
            FIXED: [],
            LOADED: [],
            OUTER: [],
            CEP_BONE_INF: [],
            CEP_BONE_SUP: [],
        }
        eps = 1e-6
        for _, tag in gmsh.model.getEntities(2):
            x, y, z = occ.getCenterOfMass(2, tag)
            bb = gmsh.model.getBoundingBox(2, tag)
            flat = abs(bb[5] - bb[2]) < eps
            if flat and abs(z + H / 2 + tp) < eps:
                fgroups[FIXED].append(tag)
            elif flat and abs(z - H / 2 - tp) < eps:
                fgroups[LOADED].append(tag)
            elif flat and abs(z + H / 2) < eps:
                fgroups[CEP_BONE_INF].append(tag)
            elif flat and abs(z - H / 2) < eps:
                fgroups[CEP_BONE_SUP].append(tag)
            elif not flat and -H / 2 - eps < bb[2] and bb[5] < H / 2 + eps:
                # lateral surfaces inside the disc: outer ones touch the full ellipse
                if bb[3] > a * (1 - 1e-6):
                    fgroups[OUTER].append(tag)
        names = {
            FIXED: "plate_bottom_fixed",
            LOADED: "plate_top_loaded",
            OUTER: "disc_outer",
            CEP_BONE_INF: "cep_bone_inferior",
            CEP_BONE_SUP: "cep_bone_superior",
        }
        for k, tags in fgroups.items():
            gmsh.model.addPhysicalGroup(2, tags, k, name=names[k])
        f = gmsh.model.mesh.field.add("Box")
        gmsh.model.mesh.field.setNumber(f, "VIn", geo.element_size_disc * size_factor)
        gmsh.model.mesh.field.setNumber(f, "VOut", geo.element_size_bone * size_factor)
        for key, val in (
            ("XMin", -a - 1),
            ("XMax", a + 1),
            ("YMin", -b - 1),
            ("YMax", b + 1),
            ("ZMin", -H / 2 - 1e-3),
            ("ZMax", H / 2 + 1e-3),
        ):
            gmsh.model.mesh.field.setNumber(f, key, val)
        gmsh.model.mesh.field.setAsBackgroundMesh(f)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)
        gmsh.option.setNumber("Mesh.RandomSeed", 1)
        gmsh.model.mesh.generate(3)
        gmsh.model.mesh.optimize("Netgen")
    data = dolfinx.io.gmsh.model_to_mesh(
        gmsh.model, comm, 0, gdim=3, partitioner=shared_facet_partitioner()
    )
    if comm.rank == 0:
        gmsh.finalize()
    mesh = data.mesh
    # Wedge: z -> z h(y)/h_mid inside the disc, plates shifted by the half height change.
    x = mesh.geometry.x
    hy = geo.height_at(x[:, 1])
    inside = np.abs(x[:, 2]) <= H / 2 + 1e-9
    x[inside, 2] *= hy[inside] / H
    up = x[:, 2] > H / 2 + 1e-9
    down = x[:, 2] < -H / 2 - 1e-9
    x[up, 2] += (hy[up] - H) / 2
    x[down, 2] -= (hy[down] - H) / 2
    n_cells = mesh.topology.index_map(3).size_global
    return DiscMesh(mesh, data.cell_tags, data.facet_tags, geo, n_cells)
