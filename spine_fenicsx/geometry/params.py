"""Parameters of the parametric L3-S1 geometry and mesh, loaded from TOML.

Units: mm and degrees. The numbers and their sources live in ``meshes/l3s1.toml`` (the
per-level tables have no defaults here; the scalar tables' defaults equal the file's values).
Loading validates every field and names the field, the value and the allowed range in the error
message.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

VERTEBRAE: tuple[str, ...] = ("L3", "L4", "L5")
DISCS: tuple[str, ...] = ("L3L4", "L4L5", "L5S1")
JOINTS: tuple[str, ...] = DISCS
#: Size factors of the named mesh levels; smaller factor = smaller elements. Every element size
#: scales with the factor (no caps), so the levels are geometrically similar refinements with a
#: constant ratio r = sqrt(2) in target element size. The realised ratio of (V/N)^(1/3) is
#: smaller (about 1.2): the 0.6-1 mm layers are thinner than their element size at every level,
#: so their flat cells grow in number like h^-2, not h^-3.
MESH_LEVELS: dict[str, float] = {"coarse": 2 ** 0.5, "default": 1.0, "fine": 2 ** -0.5,
                                 "finer": 0.5, "finest": 2 ** -1.5}

#: The one allowed range of a numeric mesh size factor (config ``mesh.size_factor``, ``run
#: --mesh``, ``mesh --level``): below 0.1 the default geometry needs tens of millions of cells,
#: above 5 its thin layers are no longer meshed through.
SIZE_FACTOR_RANGE: tuple[float, float] = (0.1, 5.0)

# Shipped as package data (meshes/l3s1.toml in the source tree is a link to it).
DEFAULT_TOML = Path(__file__).resolve().parents[1] / "data" / "l3s1.toml"


def _rng(lo: float, hi: float) -> dict[str, tuple[float, float]]:
    return {"range": (lo, hi)}


@dataclass(frozen=True)
class Body:
    """Vertebral body (mm): endplate ellipses and body heights (Remus et al. 2021)."""

    sup_depth: float = field(metadata=_rng(15, 60))
    sup_width: float = field(metadata=_rng(20, 80))
    inf_depth: float = field(metadata=_rng(15, 60))
    inf_width: float = field(metadata=_rng(20, 80))
    height_ant: float = field(metadata=_rng(15, 45))
    height_mid: float = field(metadata=_rng(15, 45))
    height_post: float = field(metadata=_rng(15, 45))


@dataclass(frozen=True)
class Posterior:
    """Posterior elements of one vertebra (mm), in its superior-endplate frame."""

    canal_width: float = field(metadata=_rng(15, 35))
    canal_depth: float = field(metadata=_rng(10, 25))
    pedicle_width: float = field(metadata=_rng(5, 25))
    pedicle_height: float = field(metadata=_rng(8, 20))
    lamina_thickness: float = field(metadata=_rng(3, 12))
    lamina_height: float = field(metadata=_rng(10, 30))
    spinous_length: float = field(metadata=_rng(15, 40))
    spinous_height: float = field(metadata=_rng(8, 30))
    spinous_thickness: float = field(metadata=_rng(4, 14))
    transverse_span: float = field(metadata=_rng(50, 110))
    transverse_height: float = field(metadata=_rng(5, 20))
    transverse_thickness: float = field(metadata=_rng(3, 15))


@dataclass(frozen=True)
class Disc:
    """Intervertebral disc (mm, deg): mid-plane ellipse, mid height, wedge, nucleus."""

    depth: float = field(metadata=_rng(20, 60))
    width: float = field(metadata=_rng(30, 80))
    height_mid: float = field(metadata=_rng(4, 20))
    wedge: float = field(metadata=_rng(0, 25))
    nucleus_area_fraction: float = field(metadata=_rng(0.2, 0.6))
    nucleus_posterior_offset: float = field(metadata=_rng(0, 5))


@dataclass(frozen=True)
class Facet:
    """Facet joint between a vertebra and the one below (mm, deg)."""

    angle_to_sagittal: float = field(metadata=_rng(0, 80))
    half_distance: float = field(metadata=_rng(8, 35))
    height: float = field(metadata=_rng(8, 25))
    width: float = field(metadata=_rng(6, 25))
    y_offset: float = field(metadata=_rng(-10, 10))
    z_offset: float = field(metadata=_rng(-10, 15))


@dataclass(frozen=True)
class Layers:
    """Thin layers (mm): cortical shell, bony endplate, CEP, facet cartilage, facet gap."""

    cortical: float = field(default=1.0, metadata=_rng(0.3, 3))
    bony_endplate: float = field(default=0.8, metadata=_rng(0.3, 3))
    cep: float = field(default=0.6, metadata=_rng(0.3, 2))
    facet_cartilage: float = field(default=1.0, metadata=_rng(0.3, 3))
    facet_gap: float = field(default=0.5, metadata=_rng(0.1, 3))
    facet_bone: float = field(default=5.0, metadata=_rng(2, 10))


@dataclass(frozen=True)
class Sacrum:
    """Upper sacrum S1 (mm, deg)."""

    sup_depth: float = field(default=29.3, metadata=_rng(15, 60))
    sup_width: float = field(default=54.8, metadata=_rng(20, 80))
    inf_depth: float = field(default=26.0, metadata=_rng(15, 60))
    inf_width: float = field(default=46.0, metadata=_rng(20, 80))
    height: float = field(default=24.0, metadata=_rng(10, 40))
    slope: float = field(default=36.0, metadata=_rng(10, 60))
    pedicle_width: float = field(default=16.0, metadata=_rng(5, 25))
    pedicle_height: float = field(default=14.0, metadata=_rng(8, 25))
    canal_width: float = field(default=30.0, metadata=_rng(15, 40))
    canal_depth: float = field(default=14.0, metadata=_rng(8, 25))


@dataclass(frozen=True)
class Construction:
    """How the posterior elements are joined (mm; ``transverse_position`` is a fraction)."""

    clearance: float = field(default=2.0, metadata=_rng(0.5, 10))
    sap_extension: float = field(default=9.0, metadata=_rng(2, 20))
    iap_extension: float = field(default=8.0, metadata=_rng(2, 20))
    pedicle_overlap: float = field(default=6.0, metadata=_rng(1, 15))
    pedicle_top_drop: float = field(default=2.0, metadata=_rng(0.5, 10))
    lamina_top_drop: float = field(default=4.0, metadata=_rng(0.5, 10))
    transverse_position: float = field(default=0.6, metadata=_rng(0, 1))
    transverse_root_overlap: float = field(default=3.0, metadata=_rng(0.5, 10))


@dataclass(frozen=True)
class Fibres:
    """Annulus fibre angle to the transverse plane (deg), inner and outer annulus."""

    angle_inner: float = field(default=45.0, metadata=_rng(0, 90))
    angle_outer: float = field(default=28.0, metadata=_rng(0, 90))


@dataclass(frozen=True)
class MeshSizes:
    """Characteristic element sizes at size_factor 1, the level ``default`` (mm)."""

    nucleus: float = field(default=6.0, metadata=_rng(0.2, 20))
    annulus: float = field(default=6.0, metadata=_rng(0.2, 20))
    cep: float = field(default=5.0, metadata=_rng(0.2, 20))
    cortical: float = field(default=5.0, metadata=_rng(0.2, 20))
    endplate: float = field(default=5.0, metadata=_rng(0.2, 20))
    cancellous: float = field(default=14.0, metadata=_rng(0.2, 30))
    posterior: float = field(default=11.0, metadata=_rng(0.2, 30))
    sacrum: float = field(default=16.0, metadata=_rng(0.2, 30))
    cartilage: float = field(default=5.0, metadata=_rng(0.2, 20))


@dataclass(frozen=True)
class FixedPoints:
    """Attachment points off the meshed bone, global frame (mm), left side (x > 0)."""

    psis: tuple[float, float, float] = (38.0, -62.0, -28.0)
    ilium_ltpl: tuple[float, float, float] = (48.0, -58.0, -12.0)
    iliac_crest: tuple[float, float, float] = (62.0, -48.0, 12.0)
    sacrum_dorsal_s1: tuple[float, float, float] = (14.0, -50.0, -20.0)
    sacrum_dorsal_s3: tuple[float, float, float] = (14.0, -62.0, -52.0)
    median_sacral_crest_s1: tuple[float, float, float] = (0.0, -58.0, -12.0)
    sacral_lamina_s1: tuple[float, float, float] = (10.0, -42.0, -6.0)
    ilium_iliolumbar: tuple[float, float, float] = (55.0, -28.0, 8.0)
    lesser_trochanter: tuple[float, float, float] = (72.0, 42.0, -175.0)
    thoracic_rod_length: float = 300.0


@dataclass(frozen=True)
class GeometryParams:
    """All parameters of the L3-S1 geometry and mesh (mm, deg)."""

    bodies: dict[str, Body]
    posterior: dict[str, Posterior]
    discs: dict[str, Disc]
    facets: dict[str, Facet]
    layers: Layers = Layers()
    sacrum: Sacrum = Sacrum()
    fibres: Fibres = Fibres()
    mesh: MeshSizes = MeshSizes()
    fixed_points: FixedPoints = FixedPoints()
    construction: Construction = Construction()
    seed: int = 1


def _check(obj: Any, where: str) -> None:
    for f in dataclasses.fields(obj):
        rng = f.metadata.get("range")
        if rng is None:
            continue
        v = getattr(obj, f.name)
        if not (isinstance(v, int | float) and rng[0] <= v <= rng[1]):
            raise ValueError(f"geometry parameter {where}.{f.name} = {v!r} outside [{rng[0]}, {rng[1]}]")


def _make(cls: type, data: dict[str, Any], where: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown geometry parameter(s) in [{where}]: {sorted(unknown)}")
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()}
    try:
        obj = cls(**kw)
    except TypeError as exc:
        raise ValueError(f"[{where}]: {exc}") from exc
    _check(obj, where)
    return obj


def params_from_dict(data: dict[str, Any]) -> GeometryParams:
    """Build validated parameters from the nested dict of a geometry TOML file."""
    for key, names in (("bodies", VERTEBRAE), ("posterior", VERTEBRAE), ("discs", DISCS),
                       ("facets", JOINTS)):
        missing = set(names) - set(data.get(key, {}))
        if missing:
            raise ValueError(f"geometry TOML: [{key}] lacks {sorted(missing)}")
    p = GeometryParams(
        bodies={v: _make(Body, data["bodies"][v], f"bodies.{v}") for v in VERTEBRAE},
        posterior={v: _make(Posterior, data["posterior"][v], f"posterior.{v}") for v in VERTEBRAE},
        discs={d: _make(Disc, data["discs"][d], f"discs.{d}") for d in DISCS},
        facets={j: _make(Facet, data["facets"][j], f"facets.{j}") for j in JOINTS},
        layers=_make(Layers, data.get("layers", {}), "layers"),
        sacrum=_make(Sacrum, data.get("sacrum", {}), "sacrum"),
        fibres=_make(Fibres, data.get("fibres", {}), "fibres"),
        mesh=_make(MeshSizes, data.get("mesh", {}), "mesh"),
        fixed_points=_make(FixedPoints, data.get("fixed_points", {}), "fixed_points"),
        construction=_make(Construction, data.get("construction", {}), "construction"),
        seed=int(data.get("seed", 1)),
    )
    return p


def load_params(path: str | Path | None = None) -> GeometryParams:
    """Load geometry parameters from a TOML file (default ``meshes/l3s1.toml``).

    Args:
        path: TOML file; None uses the project's default geometry file.

    Returns:
        The validated parameters (mm, deg).
    """
    path = Path(path) if path is not None else DEFAULT_TOML
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    return params_from_dict(data)


def size_factor(level: str | float) -> float:
    """Size factor for a named mesh level or a number (element sizes scale with it)."""
    if isinstance(level, int | float):
        lo, hi = SIZE_FACTOR_RANGE
        if not lo <= float(level) <= hi:
            raise ValueError(f"mesh size factor = {level:g} is outside [{lo:g}, {hi:g}] (or give "
                             f"a level name: {', '.join(MESH_LEVELS)})")
        return float(level)
    if level not in MESH_LEVELS:
        raise ValueError(f"mesh level {level!r} unknown; choose one of {sorted(MESH_LEVELS)}")
    return MESH_LEVELS[level]
