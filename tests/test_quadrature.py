"""R11: the default quadrature degree does not change the answer (vs degree + 2).

A confined swelling/compression step of a small two-material box (nucleus-like with Donnan
pressure for x < 0.5, annulus-like with two fibre families for x > 0.5): bottom fixed, sides
confined, top drained and loaded. Quantities of interest: mean top displacement and the mean
pressure on the base and the fluid volume change, after two backward-Euler steps.
Two variants: the right half nucleus too (smooth integrand, and a nearly uniform deformation:
passes at the default degree, measured relative change 8.6e-10 vs degree 6), and the right half
annulus with fibres (expected failure, see the xfail reason).
"""

from __future__ import annotations

import math

import dolfinx  # noqa: E402
import numpy as np
import pytest
import ufl  # noqa: E402
from mpi4py import MPI  # noqa: E402

import spine_fenicsx  # noqa: F401
from spine_fenicsx.materials import disc_materials  # noqa: E402
from spine_fenicsx.poro import PoroModel, Region  # noqa: E402
from spine_fenicsx.verification.column import (  # noqa: E402
    BOTTOM,
    SIDE_X,
    SIDE_Y,
    TOP,
    box_with_tags,
)

#: The model's default quadrature degree (``PoroModel(quadrature_degree=4)``).
DEFAULT_DEGREE = 4
ANGLE = math.radians(30.0)
FIBRES = [ufl.as_vector([math.cos(ANGLE), 0.0, s * math.sin(ANGLE)]) for s in (1.0, -1.0)]


def quantities(degree: int, fibres: bool = True) -> np.ndarray:
    comm = MPI.COMM_WORLD
    mesh, _, ft = box_with_tags(comm, (1.0, 1.0, 1.0), (2, 2, 2))
    nc = mesh.topology.index_map(3).size_local + mesh.topology.index_map(3).num_ghosts
    mid = dolfinx.mesh.compute_midpoints(mesh, 3, np.arange(nc, dtype=np.int32))
    tags = np.where(mid[:, 0] < 0.5, 1, 2).astype(np.int32)
    ct = dolfinx.mesh.meshtags(mesh, 3, np.arange(nc, dtype=np.int32), tags)
    mats = disc_materials()
    model = PoroModel(
        mesh, ct, ft,
        [Region("nucleus", (1,), mats["nucleus_pulposus"]),
         Region("annulus", (2,), mats["annulus_fibrosus"] if fibres else mats["nucleus_pulposus"],
                FIBRES if fibres else ())],
        quadrature_degree=degree,
    )
    model.fix_displacement(BOTTOM)
    model.fix_displacement(SIDE_X, (0,))
    model.fix_displacement(SIDE_Y, (1,))
    model.drain(TOP)
    model.add_traction(TOP, lambda _t: [0.0, 0.0, -0.1])
    model.build(prefix=f"quad{degree}_",
                petsc_options={"snes_rtol": 1e-13, "snes_atol": 1e-15, "snes_max_it": 20})
    t_prev = 0.0
    for t in (10.0, 100.0):
        model.set_time(t, t - t_prev)
        rec = model.solve_step()
        assert rec.converged, rec.message
        model.commit()
        t_prev = t
    out = np.array([
        model.facet_mean(model.u[2], TOP),
        model.facet_mean(model.p, BOTTOM),
        model.fluid_volume_change(),
    ])
    model.problem.destroy()
    return out


@pytest.mark.parametrize(
    "fibres",
    [
        False,
        pytest.param(True, marks=pytest.mark.xfail(strict=True, reason=(
            "tension-only fibre switch: I4 = 1 crosses the annulus cells, the integrand has a kink"
            " and the QoIs move by 4.6e-3 (degree 4 vs 6) and 1.4e-3 (6 vs 8) relative, so no"
            " degree meets 1e-8. Measured 2026-12-24: the annulus matrix without fibres moves by"
            " 4.6e-6 / 1.4e-7 / 1.9e-10 (4-6 / 6-8 / 8-10), and with the switch smoothed (an"
            " experiment, not kept: psi_f times a C2 quintic step of E / w, README 'Solver') by"
            " 1.2e-4 / 3.9e-5 / 4.3e-6 even at w = 0.2, so smoothing does not reach 1e-8 at any"
            " width that keeps the law"))),
    ],
    ids=["nucleus_only", "with_annulus_fibres"],
)
def test_default_degree_matches_degree_plus_two(fibres):
    ref = quantities(DEFAULT_DEGREE + 2, fibres)
    q = quantities(DEFAULT_DEGREE, fibres)
    assert np.all(np.abs(ref) > 1e-4), ref  # the QoIs are not trivial zeros
    rel = np.abs(q - ref) / np.abs(ref)
    assert np.all(rel <= 1e-8), (rel, q, ref)
