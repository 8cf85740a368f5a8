"""The ``reuse`` nonlinear method (spine_fenicsx.solver, docs/model.md §6.3) against Newton.

``reuse`` keeps the LU factorisation while it contracts the residual and throws away a chord
update that does not reduce it. These tests check, on a finite-strain swelling box:

- it converges to Newton's solution (same tolerances), with fewer factorisations;
- a kept factorisation that makes the residual worse is thrown away and the step redone;
- skipping the lifting term is exact when the iterate meets the Dirichlet values, and the term
  is kept when it does not;
- a wrong ``solver.method`` is refused with the field, the value and the choices named.
"""

from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI
from support import swelling_box

import spine_fenicsx  # noqa: F401
from spine_fenicsx.config import ConfigError
from spine_fenicsx.materials import disc_materials
from spine_fenicsx.poro import PoroModel, Region
from spine_fenicsx.verification.column import BOTTOM, TOP, box_with_tags

comm = MPI.COMM_WORLD
MATERIALS = disc_materials()
TOL = {"snes_rtol": 1e-12, "snes_atol": 1e-13}


def _box(method: str, prefix: str) -> PoroModel:
    """R2's swelling nucleus cube, built for ``method``."""
    return swelling_box(method, prefix, TOL)


def _max_abs(a: np.ndarray) -> float:
    return comm.allreduce(float(np.max(np.abs(a), initial=0.0)), op=MPI.MAX)


def test_reuse_reaches_newtons_solution_with_fewer_factorisations():
    ref = _box("newton", "rn_")
    rec_n = ref.solve_step()
    m = _box("reuse", "rr_")
    rec_r = m.solve_step()
    assert rec_n.converged and rec_r.converged, (rec_n.message, rec_r.message)
    assert rec_n.iterations >= 3, rec_n.residual_norms  # a genuinely nonlinear solve
    assert rec_n.factorizations == rec_n.iterations
    assert rec_r.factorizations < rec_n.factorizations, (rec_r, rec_n)
    assert rec_r.linear_solves >= rec_r.iterations >= rec_r.factorizations
    n = len(ref.w.x.array)
    diff = _max_abs(m.w.x.array[:n] - ref.w.x.array[:n])
    assert diff <= 1e-8 * _max_abs(ref.w.x.array[:n]), diff
    # Both meet the same residual test on their own final state.
    assert rec_r.residual_norms[-1] <= max(TOL["snes_atol"], 1e-12 * rec_r.residual_norms[0])
    for md in (ref, m):
        md.problem.destroy()


def test_a_kept_factorisation_that_makes_things_worse_is_thrown_away():
    ref = _box("newton", "kn_")
    assert ref.solve_step().converged
    m = _box("reuse", "kr_")
    pr = m.problem
    # After the first (Newton) update, flip the sign of the kept Jacobian: the next update is a
    # chord update (the first cut the residual to 0.18 of itself), PETSc factorises -J for it,
    # the update moves uphill and must be thrown away and redone with a new Jacobian.
    calls = []
    residual = pr._residual

    def planted(snes, x, b):
        residual(snes, x, b)
        calls.append(1)
        if len(calls) == 2:
            pr.A.scale(-1.0)

    pr._residual = planted
    rec = m.solve_step()
    assert rec.converged, rec.message
    assert rec.rejected == 1, rec
    assert rec.factorizations >= 2, rec
    n = len(ref.w.x.array)
    diff = _max_abs(m.w.x.array[:n] - ref.w.x.array[:n])
    assert diff <= 1e-8 * _max_abs(ref.w.x.array[:n]), diff
    for md in (ref, m):
        md.problem.destroy()


def test_skipping_the_lifting_is_exact_and_only_when_the_dirichlet_values_hold():
    # A prescribed top displacement: the Dirichlet values are not zero.
    def build(method: str, prefix: str) -> PoroModel:
        mesh, ct, ft = box_with_tags(comm, (1.0, 1.0, 1.0), (2, 2, 3))
        md = PoroModel(mesh, ct, ft, [Region("nucleus", (1,), MATERIALS["nucleus_pulposus"])])
        md.fix_displacement(BOTTOM)
        md.fix_displacement(TOP, (2,), lambda t: -0.01 * t)
        md.drain(TOP)
        md.set_time(5.0, 5.0)
        md.build(prefix=prefix, method=method)
        return md

    a, b = build("newton", "ln_"), build("reuse", "lr_")
    rng = np.random.default_rng(7)
    w0 = 1e-3 * rng.standard_normal(a.w.x.array.shape)
    for satisfy in (True, False):
        for md in (a, b):
            md.w.x.array[:] = w0
            if satisfy:
                for bc in md.bcs:
                    bc.set(md.w.x.array)
            md.w.x.scatter_forward()
        assert b.problem._bcs_hold(b.w.x.petsc_vec) is satisfy
        ra = a.problem.residual_vector().copy()
        rb = b.problem.residual_vector().copy()
        ra.axpy(-1.0, rb)
        assert ra.norm() <= 1e-12 * rb.norm(), (satisfy, ra.norm(), rb.norm())
        ra.destroy()
        rb.destroy()
    for md in (a, b):
        md.problem.destroy()


def test_wrong_method_is_refused_with_the_field_named():
    from spine_fenicsx.simulations.spine import load_config

    with pytest.raises(ConfigError) as e:
        load_config("standing", None, {"solver": {"method": "lu"}})
    text = str(e.value)
    assert "method" in text and "'lu'" in text and "reuse" in text and "newton" in text
    with pytest.raises(ConfigError) as e:
        load_config("standing", None, {"solver": {"predictor": "elastic"}})
    text = str(e.value)
    assert "predictor" in text and "'elastic'" in text and "rigid" in text and "none" in text
    with pytest.raises(ConfigError) as e:
        load_config("standing", None, {"solver": {"predictor_jacobian": "bone"}})
    text = str(e.value)
    assert "predictor_jacobian" in text and "'bone'" in text and "soft-tissue" in text
    with pytest.raises(ConfigError) as e:
        load_config("standing", None, {"solver": {"predictor_rtol": 0.0}})
    assert "predictor_rtol" in str(e.value) and "0.0" in str(e.value)
    with pytest.raises(ConfigError) as e:
        load_config("standing", None, {"solver": {"keep_factorisations": "yes"}})
    assert "keep_factorisations" in str(e.value) and "'yes'" in str(e.value), str(e.value)
    with pytest.raises(ConfigError) as e:
        load_config("standing", None, {"solver": {"keep_factorisations_max_dofs": -1}})
    text = str(e.value)
    assert "keep_factorisations_max_dofs" in text and "-1" in text and ">= 0" in text, text
    with pytest.raises(ValueError, match="solver method"):
        _box("chord", "bad_")
    with pytest.raises(ConfigError) as e:
        load_config("standing", None, {"solver": {"reuse_contraction": 1.5}})
    assert "reuse_contraction" in str(e.value) and "1.5" in str(e.value)


def _predicted_box(prefix: str) -> PoroModel:
    """The box of :func:`_box` (method ``reuse``) with an interior block held rigid in the
    predictor (in the spine: each vertebra's bone)."""
    from spine_fenicsx.muscles.coupling import displacement_nodes
    from spine_fenicsx.rigid import RigidBodyReduction

    m = _box("reuse", prefix)
    nodes = displacement_nodes(m.W, u_sub=0)
    X = nodes.coords
    inner = ((X[:, 0] > 0.1) & (X[:, 0] < 0.9) & (X[:, 1] > 0.1) & (X[:, 1] < 0.9)
             & (X[:, 2] > 0.6))
    assert comm.allreduce(int(inner.sum())) >= 3
    m.problem.predictor = RigidBodyReduction(comm, m.problem.x, [(nodes.local[inner], X[inner])],
                                             np.zeros(0, dtype=np.int64))
    return m


@pytest.mark.parametrize("jacobian", ["full", "inexact"])
def test_rigid_predictor_reaches_the_same_solution(jacobian):
    """The predictor (``solver.predictor = "rigid"``) only changes where the full updates start.

    An interior block of the swelling cube is held rigid in the predictor (in the spine: each
    vertebra's bone); the full updates then add its deformation. The converged state equals the
    one without the predictor to the solver's tolerance, and the predictor did factorise.
    ``inexact``: the predictor assembles the Jacobian of another form (in the spine: the
    residual without the bone, ``set_predictor_jacobian``), here 0.8 of the true one, so that
    its updates overshoot by 25 %: the solution is still the same. The predictor's reduced
    matrix is freed after the prediction (its memory).
    """
    ref = _box("reuse", "pn_")
    assert ref.solve_step().converged
    m = _predicted_box("pp_")
    if jacobian == "inexact":
        m.problem.set_predictor_jacobian(0.8 * m.residual_form())
        with pytest.raises(ValueError, match="no region named.*'bone'"):
            m.residual_form(without=["bone"])
    rec = m.solve_step()
    assert rec.converged, rec.message
    assert rec.predictor_factorizations >= 1 and rec.predictor_updates >= 1, rec
    assert m.problem.predictor.Ar is None
    # the predictor's updates are not Newton updates of the full system: the residual after
    # them is the second entry of the record, and the convergence test is relative to the first
    assert len(rec.residual_norms) == rec.iterations + 2
    n = len(ref.w.x.array)
    diff = _max_abs(m.w.x.array[:n] - ref.w.x.array[:n])
    assert diff <= 1e-8 * _max_abs(ref.w.x.array[:n]), diff
    for md in (ref, m):
        md.problem.destroy()


def test_kept_factorisations_analyse_once_and_give_the_same_states():
    """``solver.keep_factorisations``: three steps of the box with the predictor.

    With the factorisations freed between solves (``false``) MUMPS analyses the full and the
    reduced pattern again in every solve; kept (``true``, the spine's default), each pattern is
    analysed once (PETSc's count of MatLUFactorSym), the reduced matrix stays from solve to
    solve, and the states equal the freed ones to the solver's tolerance (the numerical
    factorisations are of the same matrices; only the ordering was computed from the first
    step's values). ``destroy`` frees the kept reduced matrix too.
    """
    from petsc4py import PETSc

    PETSc.Log.begin()
    analyses = PETSc.Log.Event("MatLUFactorSym")
    states, counts = {}, {}
    for keep in (False, True):
        m = _predicted_box(f"pk{int(keep)}_")
        m.problem.keep_factorisations = keep
        n0 = analyses.getPerfInfo()["count"]
        for k in range(3):
            if k:
                m.commit()
                m.set_time(100.0 * (k + 1), 100.0)
            rec = m.solve_step()
            assert rec.converged and rec.predictor_factorizations >= 1, rec
            assert (m.problem.predictor.Ar is not None) == keep
        counts[keep] = analyses.getPerfInfo()["count"] - n0
        states[keep] = m.w.x.array.copy()
        pred = m.problem.predictor
        m.problem.destroy()
        assert pred.Ar is None or pred.Ar.handle == 0  # freed with the solver
    assert counts == {False: 6, True: 2}, counts
    diff = _max_abs(states[True] - states[False])
    assert diff <= 1e-8 * _max_abs(states[False]), diff


def test_factorisations_are_kept_only_up_to_the_dof_bound():
    """``keep_factorisations_max_dofs``: the factorisations stay from step to step for systems
    up to the bound (the coarse and default meshes, 97,912 and 150,261 dofs on 2 ranks) and are
    freed above it (fine, finer), where keeping saved 2 % of the time for 24 % more memory;
    ``keep_factorisations = false`` frees them at any size, and a bound of 0 never keeps."""
    from spine_fenicsx.simulations.spine import load_config

    default = load_config("standing", None, {}).solver
    bound = default.keep_factorisations_max_dofs
    assert default.keep_factorisations and 150_261 <= bound < 254_325
    assert default.keeps_factorisations(150_261) and default.keeps_factorisations(bound)
    assert not default.keeps_factorisations(bound + 1)
    assert not default.keeps_factorisations(452_188)
    off = load_config("standing", None, {"solver": {"keep_factorisations": False}}).solver
    assert not off.keeps_factorisations(1000)
    never = load_config("standing", None, {"solver": {"keep_factorisations_max_dofs": 0}}).solver
    assert not never.keeps_factorisations(1)
    huge = load_config("standing", None,
                       {"solver": {"keep_factorisations_max_dofs": 10**7}}).solver
    assert huge.keeps_factorisations(452_188)


@pytest.mark.parametrize("method", ["newton", "reuse"])
def test_the_mumps_options_reach_mumps(method):
    """DEFAULT_PETSC_OPTIONS' MUMPS controls are in the factor that solves (they are read when
    the factor is created, at the first factorisation: until 2026-12-24 they were removed from
    the options database before that, and MUMPS ran with its own defaults)."""
    from spine_fenicsx.solver import DEFAULT_PETSC_OPTIONS

    m = _box(method, f"mo{method}_")
    assert m.solve_step().converged
    F = m.problem.snes.getKSP().getPC().getFactorMatrix()
    for key in ("mat_mumps_icntl_14", "mat_mumps_icntl_24"):
        assert F.getMumpsIcntl(int(key.rsplit("_", 1)[1])) == DEFAULT_PETSC_OPTIONS[key], key
    m.problem.destroy()


def test_a_failing_predictor_fails_the_solve_with_the_reason():
    """A PETSc error in the predictor's linear solve ends the solve, not converged, saying so."""
    from petsc4py import PETSc

    from spine_fenicsx.rigid import RigidBodyReduction

    m = _box("reuse", "pf_")
    m.problem.predictor = RigidBodyReduction(comm, m.problem.x, [], np.zeros(0, dtype=np.int64))

    def broken(_atol):
        raise PETSc.Error(73)

    m.problem._predict = broken
    rec = m.solve_step()
    assert not rec.converged
    assert rec.reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE, rec
    assert "predictor" in rec.message and rec.factorizations == 0, rec
    m.problem.destroy()
