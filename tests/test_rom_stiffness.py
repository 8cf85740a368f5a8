"""benchmarks/rom_stiffness.py on a hand-made rom case folder (no FE solve).

The folder holds a neutral row and one at 10 N·m. The moments are written with the sign
conventions of load_sharing.csv as its module docstring states them (flexion = -M_x, left lateral
bending = +M_y, left axial rotation = -M_z, N·m; simulations/spine/load_sharing.py), so the
expected stiffnesses and lever arm follow by hand.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "rom_stiffness.py"
LEVELS = ("L3L4", "L4L5", "L5S1")


def _bench():
    spec = importlib.util.spec_from_file_location("rom_stiffness", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["rom_stiffness"] = mod
    spec.loader.exec_module(mod)
    return mod


def _write(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _sharing_row(step: int, level: str, structure: str, M: np.ndarray, F: np.ndarray) -> dict:
    """A load_sharing.csv row from a global moment vector M (N·m) and force F (N, x left,
    y anterior)."""
    return {"step": step, "t_s": float(step), "level": level, "structure": structure,
            "flexion_Nm": -M[0], "lateral_bending_Nm": M[1], "axial_rotation_Nm": -M[2],
            "force_cranial_N": 0.0, "force_anterior_N": F[1], "force_left_N": F[0]}


def _case(folder: Path, disc_m: dict, contact_m: dict, contact_f: dict, rot: dict, anat: dict):
    """Left axial rotation: the applied moment +10 N·m of left rotation, M_z = -10 N·m."""
    folder.mkdir(parents=True)
    hist = []
    for step, moment in ((0, 0.0), (1, 10.0)):
        row = {"step": step, "t_s": float(step), "moment_Nm": moment}
        for d in (*LEVELS, "L3S1"):  # the columns rom.case_curves reads
            for m in ("flexion", "lateral_bending", "axial_rotation"):
                row[f"rot_{m}_{d}_deg"] = rot[d] * step if m == "axial_rotation" else 0.0
                row[f"anat_{m}_{d}_deg"] = anat[d][m] * step
            if d != "L3S1":
                row[f"idp_{d}_MPa"] = 0.0
        hist.append(row)
    _write(folder / "history.csv", hist)
    sharing = []
    for d in LEVELS:
        sharing.append(_sharing_row(1, d, "applied", np.array([0.0, 0.0, -10.0]), np.zeros(2)))
        sharing.append(_sharing_row(1, d, "disc", disc_m[d], np.zeros(2)))
        sharing.append(_sharing_row(1, d, "facet_R", contact_m[d], contact_f[d]))
        sharing.append(_sharing_row(1, d, "facet_L", np.zeros(3), np.zeros(2)))
    _write(folder / "load_sharing.csv", sharing)


def test_disc_and_contact_stiffness_and_lever_arm(tmp_path):
    tmp_path = tmp_path / f"rank{MPI.COMM_WORLD.rank}"  # file logic only: each rank its own copy
    bench = _bench()
    # global axes: the disc resists 6 N·m and the right facet 4 N·m of the left rotation (M_z > 0
    # opposes the applied -10 N·m), the facet with 100 N at 40 mm
    disc = {d: np.array([0.0, 0.0, 6.0]) for d in LEVELS}
    contact = {d: np.array([0.0, 0.0, 4.0]) for d in LEVELS}
    force = {d: np.array([60.0, -80.0]) for d in LEVELS}
    rot = {"L3L4": 2.0, "L4L5": 3.0, "L5S1": 4.0, "L3S1": 9.0}
    # anatomical rotation columns: the lower vertebra's own axial rotation, made up
    anat = {d: {"flexion": 0.0, "lateral_bending": 0.5, "axial_rotation": 1.0 + i}
            for i, d in enumerate((*LEVELS, "L3S1"))}
    _case(tmp_path / "axial_rotation_left", disc, contact, force, rot, anat)
    rows = bench.case_rows(tmp_path / "axial_rotation_left", "axial_rotation_left")
    assert [r["level"] for r in rows] == ["L3/L4", "L4/L5", "L5/S1"]
    for r, d in zip(rows, LEVELS, strict=True):
        assert r["moment"] == 10.0 and r["rot"] == pytest.approx(rot[d])
        assert r["disc"] == pytest.approx(6.0) and r["contact"] == pytest.approx(4.0)
        assert r["force"] == pytest.approx(100.0) and r["arm"] == pytest.approx(40.0)

    # anatomical axes: moments whose only part is about the lower vertebra's cranial axis Q[:, 2]
    # must come out as that part, whatever the tilt (S1 is tilted by 36 deg in this model)
    folder = tmp_path / "anat" / "axial_rotation_left"
    axes = {d: bench.lower_axes(d) for d in LEVELS}
    assert np.degrees(np.arccos(axes["L5S1"][2, 2])) > 30.0  # S1's cranial axis is tilted
    # a left axial rotation moment about an axis c is -m c (left = -M_z about the vertical), so a
    # structure resisting it by m exerts +m c
    disc = {d: 5.0 * axes[d][:, 2] for d in LEVELS}
    contact = {d: 3.0 * axes[d][:, 2] for d in LEVELS}
    _case(folder, disc, contact, force, rot, anat)
    rows = bench.case_rows(folder, "axial_rotation_left", "anatomical")
    for r, d in zip(rows, LEVELS, strict=True):
        assert r["rot"] == pytest.approx(anat[d]["axial_rotation"])
        assert r["disc"] == pytest.approx(5.0) and r["contact"] == pytest.approx(3.0)
        assert np.isnan(r["force"]) and np.isnan(r["arm"])

    # a run built on another geometry file ([mesh] geometry in its summary.json inputs): its own
    # axes, here S1 with a sacral slope of 20 instead of 36 deg
    from spine_fenicsx.geometry.params import DEFAULT_TOML

    text = DEFAULT_TOML.read_text()
    assert "slope = 36.0 " in text
    geo = tmp_path / "slope20.toml"
    geo.write_text(text.replace("slope = 36.0 ", "slope = 20.0 "))
    other = {d: bench.lower_axes(d, str(geo)) for d in LEVELS}
    assert np.degrees(np.arccos(other["L5S1"][2, 2])) < 25.0  # the edited file's S1
    folder = tmp_path / "geo" / "axial_rotation_left"
    _case(folder, {d: 5.0 * other[d][:, 2] for d in LEVELS},
          {d: 3.0 * other[d][:, 2] for d in LEVELS}, force, rot, anat)
    (folder / "summary.json").write_text(json.dumps({"inputs": {"mesh": {"geometry": str(geo)}}}))
    rows = bench.case_rows(folder, "axial_rotation_left", "anatomical")
    for r in rows:
        assert r["disc"] == pytest.approx(5.0) and r["contact"] == pytest.approx(3.0)


def test_a_folder_without_rom_cases_is_refused(tmp_path):
    with pytest.raises(SystemExit, match=r"--results .*: no <case>/load_sharing.csv"):
        _bench().main(["--results", str(tmp_path)])
