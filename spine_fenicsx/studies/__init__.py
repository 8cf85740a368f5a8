"""Mesh refinement and parameter studies over any registered simulation.

A study sees a simulation only through a :class:`Simulation` record in a small registry:

* ``run(overrides, comm, out) -> dict[str, float]`` runs it with the config ``overrides`` (a
  nested dict as taken by the simulation's ``load_config``) on the communicator ``comm``, writes
  everything to the run folder ``out`` (with ``config.toml`` and ``status.json`` as every run folder
  has, see :mod:`spine_fenicsx.output`) and returns its quantities of interest; for refinement it
  also returns ``cells`` and ``volume_mm3`` (the representative size is h = (V/N)^(1/3));
* ``resolve(overrides) -> dict`` validates the overrides and returns the full configuration as a
  plain dict (raises ``ConfigError`` naming the field); used to reject bad runs before any is
  started and to decide whether a finished run can be reused (resume);
* ``parameters`` maps study parameter names (``delta_pi0``, ``k0_np``, ``cce_scale``...) to the
  dotted config path(s) they set; a simulation declares only the names that mean something for
  it, and ``unavailable`` says why a standard name is missing (``cce_scale`` on the disc).

The isolated disc and the four full-spine simulations (``standing``, ``standing-no-muscles``,
``night-rest``, ``standing-after-rest`` of ``simulations/spine/``) are registered here, on first
use (:data:`_BUILTIN`), with :func:`driver_simulation`: any driver that follows the IsolatedDisc
pattern (``Driver(cfg, comm).run(out)`` writing ``summary.json`` and a history, and a
``load_config(path, overrides)``) is one call::

    from spine_fenicsx.studies import disc_parameters, driver_simulation, register

    register("my-sim", driver_simulation(
        "my-sim", MyDriver, my_load_config,
        parameters={**disc_parameters("materials"), "sigma0": ("muscles.sigma0",)},
        default_quantities=("idp_L4L5_MPa", "muscle_L4_N")))

placed at the bottom of the driver's module, with the module named in
:data:`SIMULATION_MODULES` (imported when a name is not registered yet), or added to
:data:`_BUILTIN` here.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import re
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spine_fenicsx.config import ConfigError, dumps_toml, merge
from spine_fenicsx.simulations.registry import ISOLATED_DISC, SPINE_PROTOCOLS

Runner = Callable[[dict, Any, Path], dict[str, float]]

#: Modules imported (if present) when a simulation name is not registered yet; each registers its
#: simulations on import.
SIMULATION_MODULES: tuple[str, ...] = ()

#: Standard study parameter names and what they mean (each simulation maps them to config paths).
STANDARD_PARAMETERS: dict[str, str] = {
    "delta_pi0": "Donnan osmotic pressure of the nucleus at J = 1 (MPa)",
    "cce_scale": "scale factor of the fascicle activation constants C_CE (-)",
    "sigma0": "fascicle maximal active stress sigma0 (MPa)",
    "k0_np": "initial permeability of the nucleus (mm^4/(N s))",
    "k0_af": "initial permeability of the annulus (mm^4/(N s))",
    "k0_cep": "initial permeability of the cartilage endplates (mm^4/(N s))",
    "fibre_k1": "annulus fibre stiffness k1 (MPa)",
}

_MUSCLE_ONLY = (
    "a muscle parameter: only simulations with fascicles (the full-spine ones) declare it"
)


@dataclass(frozen=True)
class Simulation:
    """A simulation as the studies see it (see the module docstring).

    Attributes:
        name: registry name (``isolated-disc``).
        run: ``(overrides, comm, out) -> quantities``; collective on ``comm``, same dict on every
            rank of ``comm``.
        resolve: ``overrides -> full config as a plain dict``; raises ConfigError.
        parameters: study parameter name -> dotted config paths it sets.
        unavailable: standard parameter name -> why this simulation does not have it.
        default_quantities: quantities reported by default (IDP, forces...).
        quantities: every quantity ``run`` returns, when known in advance (for early errors).
        quick: overrides of ``--quick`` (short protocol, no heavy output).
        study: overrides applied to every study run (e.g. no PNG render per run).
        refine: overrides applied to refinement runs so that the time discretisation does not
            depend on the mesh (e.g. dt growth independent of Newton counts).
        levels: mesh level name -> size factor (smaller = finer).
        mesh_overrides: level name -> overrides selecting that mesh level.
    """

    name: str
    run: Runner
    resolve: Callable[[dict], dict]
    parameters: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    unavailable: Mapping[str, str] = field(default_factory=dict)
    default_quantities: tuple[str, ...] = ()
    quantities: tuple[str, ...] = ()
    quick: dict = field(default_factory=dict)
    study: dict = field(default_factory=dict)
    refine: dict = field(default_factory=dict)
    levels: Mapping[str, float] = field(default_factory=dict)
    mesh_overrides: Callable[[str], dict] = field(default=lambda level: {"mesh": {"level": level}})

    def parameter_paths(self, name: str) -> tuple[str, ...]:
        """Config paths set by the study parameter ``name`` (a dotted path stands for itself).

        Raises:
            ConfigError: the name is not a parameter of this simulation.
        """
        if name in self.parameters:
            return tuple(self.parameters[name])
        if "." in name:
            return (name,)
        why = self.unavailable.get(name)
        avail = ", ".join(sorted(self.parameters)) or "none"
        if why:
            raise ConfigError(
                f"parameter {name!r} is not defined for simulation {self.name!r}: {why}; "
                f"available: {avail} (or a dotted config path such as materials.x.y)"
            )
        raise ConfigError(
            f"unknown parameter {name!r} for simulation {self.name!r}; available: {avail} "
            "(or a dotted config path such as materials.x.y)"
        )


_REGISTRY: dict[str, Simulation] = {}


def register(name: str, runner: Simulation | Runner) -> None:
    """Register a simulation under ``name`` (a :class:`Simulation`, or a bare run function).

    A bare ``run(overrides, comm, out)`` gets no named parameters (dotted config paths still work)
    and no validation before the runs (``resolve`` returns the overrides themselves).
    """
    if not isinstance(runner, Simulation):
        runner = Simulation(name=name, run=runner, resolve=lambda o: json.loads(json.dumps(o)))
    _REGISTRY[name] = runner


def get_simulation(name: str) -> Simulation:
    """The registered simulation ``name`` (importing :data:`SIMULATION_MODULES` if needed).

    Raises:
        ConfigError: no simulation of that name.
    """
    if name in _BUILTIN and name not in _REGISTRY:
        try:
            _BUILTIN[name]()
        except (ImportError, AttributeError, TypeError) as e:
            raise ConfigError(f"simulation {name!r} is not available: {e}") from e
    if name not in _REGISTRY:
        import importlib

        for mod in SIMULATION_MODULES:
            with contextlib.suppress(ImportError):
                importlib.import_module(mod)
    if name not in _REGISTRY:
        raise ConfigError(
            f"unknown simulation {name!r}; registered: {', '.join(sorted(_REGISTRY))}"
        )
    return _REGISTRY[name]


def available_simulations() -> list[str]:
    """Names of the registered simulations."""
    import importlib

    for name, reg in _BUILTIN.items():
        if name not in _REGISTRY:
            with contextlib.suppress(ImportError, AttributeError, TypeError, ConfigError):
                reg()
    for mod in SIMULATION_MODULES:
        with contextlib.suppress(ImportError):
            importlib.import_module(mod)
    return sorted(_REGISTRY)


# ---------------------------------------------------------------------------------------------
# Config-path helpers
# ---------------------------------------------------------------------------------------------


def set_path(d: dict, path: str, value: Any) -> dict:
    """A copy of the nested dict ``d`` with ``a.b.c`` set to ``value``."""
    keys = path.split(".")
    patch: dict = {keys[-1]: value}
    for k in reversed(keys[:-1]):
        patch = {k: patch}
    return merge(d, patch)


def get_path(d: Mapping, path: str) -> Any:
    """The value at ``a.b.c`` of a nested dict.

    Raises:
        ConfigError: the path does not exist.
    """
    cur: Any = d
    for k in path.split("."):
        if not isinstance(cur, Mapping) or k not in cur:
            raise ConfigError(f"config path {path!r} does not exist (no {k!r})")
        cur = cur[k]
    return cur


def parse_value(text: str) -> Any:
    """A command-line value as TOML would read it (int, float, bool, else string)."""
    t = text.strip()
    try:
        return tomllib.loads(f"v = {t}")["v"]
    except tomllib.TOMLDecodeError:
        return t


def parse_assignments(items: Sequence[str] | None) -> dict:
    """``["protocol.swelling_time=300", ...]`` -> nested overrides dict."""
    out: dict = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError(f"--set expects PATH=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out = set_path(out, k.strip(), parse_value(v))
    return out


def canonical(d: Any) -> str:
    """A canonical JSON text of a config dict (for equality checks)."""
    return json.dumps(d, sort_keys=True, default=str)


# ---------------------------------------------------------------------------------------------
# Running a set of cases: groups of ranks, one folder per run, resume
# ---------------------------------------------------------------------------------------------

STUDY_RUN_FILE = "study_run.json"


@dataclass(frozen=True)
class Case:
    """One run of a study: a folder name, the values that define it and its overrides."""

    key: str
    values: dict[str, Any]
    overrides: dict


@dataclass
class CaseResult:
    """What a run produced (the same on every rank after :func:`run_cases`)."""

    index: int
    key: str
    values: dict[str, Any]
    quantities: dict[str, float]
    state: str  # "computed", "resumed" or "failed"
    completed: bool
    wall_s: float
    group: int
    message: str = ""


def folder_name(values: Mapping[str, Any]) -> str:
    """A readable, file-system safe folder name for a set of parameter values."""
    if not values:
        return "baseline"
    s = "__".join(f"{k}={v}" for k, v in values.items())
    s = re.sub(r"[^A-Za-z0-9._=+-]", "_", s)
    if len(s) > 120:
        import hashlib

        s = s[:100] + "-" + hashlib.sha1(s.encode()).hexdigest()[:12]
    return s


def _config_matches(folder: Path, resolved: dict) -> bool:
    """True if the run in ``folder`` completed with the configuration ``resolved``."""
    try:
        status = json.loads((folder / "status.json").read_text())
        record = json.loads((folder / STUDY_RUN_FILE).read_text())
    except (OSError, ValueError):
        return False
    if status.get("state") != "completed" or record.get("state") != "completed":
        return False
    if record.get("config") != canonical(resolved):
        return False
    cfg_file = folder / "config.toml"
    if cfg_file.is_file():
        try:
            written = tomllib.loads(cfg_file.read_text())
            expected = tomllib.loads(dumps_toml(json.loads(canonical(resolved))))
        except (tomllib.TOMLDecodeError, TypeError, ValueError):
            return False
        return canonical(written) == canonical(expected)
    return True


def run_cases(
    sim: Simulation,
    cases: Sequence[Case],
    out: str | Path,
    comm: Any = None,
    group_size: int | None = None,
    log: Callable[[str], None] | None = None,
    resume: bool = True,
) -> list[CaseResult]:
    """Run the cases, concurrently in groups of ``group_size`` ranks, each in ``out/runs/<key>``.

    ``comm`` (default MPI.COMM_WORLD) is split into ``comm.size // group_size`` groups with
    ``comm.Split``; case i goes to group i mod n_groups, so with one group (serially, or
    ``group_size = comm.size``) the cases run one after the other on all ranks. A case whose folder
    holds a completed run with the same resolved configuration (``status.json`` "completed",
    ``config.toml`` and ``study_run.json`` matching) is not rerun: its stored quantities are used.
    ``resume=False`` reruns everything. A run that raises is recorded as failed (the others go
    on). Collective on ``comm``; returns the results in case order on every rank.

    Raises:
        ConfigError: a bad group size or a case the simulation rejects (before anything runs).
    """
    from mpi4py import MPI

    comm = MPI.COMM_WORLD if comm is None else comm
    gsize = comm.size if group_size is None else int(group_size)
    if gsize < 1 or comm.size % gsize != 0:
        raise ConfigError(f"--group-size {gsize} must divide the number of MPI ranks ({comm.size})")
    resolved = [sim.resolve(c.overrides) for c in cases]  # ConfigError before any run
    out = Path(out)
    n_groups = comm.size // gsize
    color = comm.rank // gsize
    sub = comm.Split(color, comm.rank)
    say = log or (lambda m: None)
    local: list[CaseResult] = []
    try:
        for i, case in enumerate(cases):
            if i % n_groups != color:
                continue
            folder = out / "runs" / case.key
            ok = False
            if sub.rank == 0:
                ok = resume and _config_matches(folder, resolved[i])
            ok = sub.bcast(ok, root=0)
            if ok:
                rec = None
                if sub.rank == 0:
                    rec = json.loads((folder / STUDY_RUN_FILE).read_text())
                rec = sub.bcast(rec, root=0)
                if sub.rank == 0:
                    say(f"[group {color}] {case.key}: completed earlier, reused ({folder})")
                local.append(
                    CaseResult(
                        i,
                        case.key,
                        case.values,
                        rec["quantities"],
                        "resumed",
                        True,
                        float(rec.get("wall_s", 0.0)),
                        color,
                    )
                )
                continue
            if sub.rank == 0:
                say(f"[group {color}] {case.key}: running on {sub.size} rank(s) -> {folder}")
            t0 = time.perf_counter()
            message = ""
            try:
                q = dict(sim.run(case.overrides, sub, folder))
                state = "computed"
            except Exception as e:  # noqa: BLE001  (one failed run must not stop the study)
                q, state, message = {}, "failed", f"{type(e).__name__}: {e}"
                if sub.rank == 0:
                    say(f"[group {color}] {case.key}: FAILED: {message}")
            wall = time.perf_counter() - t0
            completed = state == "computed" and bool(q.get("completed", 1.0))
            if sub.rank == 0 and folder.is_dir():
                record = {
                    "key": case.key,
                    "values": case.values,
                    "overrides": case.overrides,
                    "config": canonical(resolved[i]),
                    "quantities": q,
                    "state": "completed" if completed else ("failed" if message else "stopped"),
                    "message": message,
                    "wall_s": wall,
                    "ranks": sub.size,
                }
                (folder / STUDY_RUN_FILE).write_text(
                    json.dumps(record, indent=2, default=_finite_or_str)
                )
            local.append(
                CaseResult(i, case.key, case.values, q, state, completed, wall, color, message)
            )
            gc.collect()
            sub.Barrier()
    finally:
        gathered = comm.gather(local if sub.rank == 0 else [], root=0)
        sub.Free()
    results: list[CaseResult] | None = None
    if comm.rank == 0:
        results = sorted((r for part in gathered for r in part), key=lambda r: r.index)
    return comm.bcast(results, root=0)


def _finite_or_str(o: Any) -> Any:
    if hasattr(o, "item"):
        return o.item()
    return str(o)


# ---------------------------------------------------------------------------------------------
# Drivers following the IsolatedDisc pattern
# ---------------------------------------------------------------------------------------------


def _mesh_measures(mesh: Any) -> dict[str, float]:
    import dolfinx.fem
    import ufl

    one = dolfinx.fem.form(1.0 * ufl.dx(domain=mesh))
    vol = mesh.comm.allreduce(dolfinx.fem.assemble_scalar(one))
    cells = mesh.topology.index_map(mesh.topology.dim).size_global
    return {"cells": float(cells), "volume_mm3": float(vol)}


def _find_mesh(sim: Any) -> Any:
    for path in ("mesh", "disc.mesh", "model.mesh", "spine.sm.mesh", "spine.model.mesh"):
        obj = sim
        try:
            for a in path.split("."):
                obj = getattr(obj, a)
        except AttributeError:
            continue
        if hasattr(obj, "topology"):
            return obj
    return None


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, bool):
            out[name] = 1.0 if v else 0.0
        elif isinstance(v, int | float):
            out[name] = float(v)
        elif isinstance(v, Mapping):
            out.update(_flatten(v, f"{name}."))
    return out


def summary_quantities(folder: Path, rows: Sequence[Mapping[str, Any]] = ()) -> dict[str, float]:
    """Quantities of a finished run: its ``summary.json`` and the end of its history.

    * numeric entries of ``folder/summary.json``, nested tables flattened with dots
      (``levels.L4L5.idp_MPa``); booleans become 1.0/0.0;
    * every numeric history column at the last step under its own name (``idp_L4L5_MPa``,
      ``muscle_L4_N``), unless the summary has that name;
    * for the columns named ``*_MPa`` or ``*_N`` (pressures, forces) also ``<stem>_max_<unit>`` and
      ``<stem>_min_<unit>`` over the run (``idp_max_MPa``).
    """
    q = _flatten(json.loads((folder / "summary.json").read_text()))
    if rows:
        for col in rows[0]:
            vals = [float(r[col]) for r in rows if isinstance(r.get(col), int | float)]
            if not vals or len(vals) != len(rows) or isinstance(rows[0][col], bool):
                continue
            q.setdefault(col, vals[-1])
            if col.endswith("_MPa") or col.endswith("_N"):
                stem, unit = col.rsplit("_", 1)
                q.setdefault(f"{stem}_max_{unit}", max(vals))
                q.setdefault(f"{stem}_min_{unit}", min(vals))
    return q


def driver_simulation(
    name: str,
    driver: Callable[[Any, Any], Any],
    load_config: Callable[..., Any],
    **kwargs: Any,
) -> Simulation:
    """A :class:`Simulation` for a driver class following the IsolatedDisc pattern.

    ``driver(cfg, comm).run(out)`` returns a result with ``completed`` and writes
    ``out/summary.json``; ``load_config(None, overrides)`` validates. The quantities are the
    summary entries and end-of-history values (:func:`summary_quantities`), ``completed`` (1/0),
    and ``cells`` and ``volume_mm3`` of the driver's mesh (found at ``mesh``, ``disc.mesh``,
    ``model.mesh``, ``spine.sm.mesh`` or ``spine.model.mesh``).

    Args:
        name: registry name.
        driver: the simulation class.
        load_config: its ``load_config(path, overrides)``.
        **kwargs: any other :class:`Simulation` field (parameters, default_quantities...).
    """
    from spine_fenicsx.config import to_dict

    def resolve(overrides: dict) -> dict:
        return json.loads(canonical(to_dict(load_config(None, overrides))))

    def run(overrides: dict, comm: Any, out: Path) -> dict[str, float]:
        cfg = load_config(None, overrides)
        sim = driver(cfg, comm)
        result = sim.run(out)
        q: dict[str, float] = {}
        if comm.rank == 0:
            hist = getattr(sim, "history", None)
            q = summary_quantities(Path(out), getattr(hist, "rows", ()))
        q = comm.bcast(q, root=0)
        mesh = _find_mesh(sim)
        if mesh is not None:
            q.update(_mesh_measures(mesh))
        q["completed"] = 1.0 if getattr(result, "completed", True) else 0.0
        return {k: float(v) for k, v in q.items() if v is not None and not math.isnan(float(v))}

    return Simulation(name=name, run=run, resolve=resolve, **kwargs)


def disc_parameters(prefix: str = "materials") -> dict[str, tuple[str, ...]]:
    """The disc-tissue study parameters for a config whose tissues live under ``prefix``."""
    np_, af, cep = (
        f"{prefix}.{t}" for t in ("nucleus_pulposus", "annulus_fibrosus", "cartilage_endplate")
    )
    return {
        "delta_pi0": (f"{np_}.delta_pi0",),
        "k0_np": (f"{np_}.k0",),
        "k0_af": (f"{af}.k0",),
        "k0_cep": (f"{cep}.k0",),
        "fibre_k1": (f"{af}.fibre_k1",),
    }


#: Short protocol of ``--quick`` for the isolated disc, and what the tests use.
ISOLATED_DISC_QUICK: dict = {
    "protocol": {"swelling_time": 300.0, "ramp_time": 60.0, "hold_time": 60.0},
    "output": {"xdmf": False, "plots": False, "render": False},
}


def _register_isolated_disc() -> None:
    def driver(cfg: Any, comm: Any) -> Any:
        from spine_fenicsx.simulations.isolated_disc import IsolatedDisc

        return IsolatedDisc(cfg, comm)

    def load(path: Any, overrides: dict | None) -> Any:
        from spine_fenicsx.simulations.isolated_disc import load_config

        return load_config(path, overrides)

    from spine_fenicsx.disc_mesh import MESH_LEVELS

    register(
        "isolated-disc",
        driver_simulation(
            "isolated-disc",
            driver,
            load,
            parameters=disc_parameters("materials"),
            unavailable={"cce_scale": _MUSCLE_ONLY, "sigma0": _MUSCLE_ONLY},
            default_quantities=(
                "idp_after_swelling_MPa",
                "idp_end_of_ramp_MPa",
                "idp_end_MPa",
                "height_change_end_mm",
            ),
            quick=ISOLATED_DISC_QUICK,
            study={"output": {"render": False}},
            # dt grows by `grow` after every converged step whatever the Newton count, so every
            # mesh level takes the same time steps (unless a step fails and is cut).
            refine={"time": {"newton_fast": 1000, "newton_slow": 1000}},
            levels=dict(MESH_LEVELS),
        ),
    )


def _register_spine() -> None:
    """The full-spine simulations of ``simulations/spine/`` (registered on first use)."""
    from spine_fenicsx.geometry import DISCS, MESH_LEVELS, VERTEBRAE
    from spine_fenicsx.materials import _read_csv
    from spine_fenicsx.simulations import spine

    # The muscle groups of data/fascicles.csv, in file order.
    groups = list(dict.fromkeys(str(r["group"]) for r in _read_csv("fascicles.csv")))
    for name in spine.SIMULATIONS:

        def load(path: Any, overrides: dict | None, _n: str = name) -> Any:
            return spine.load_config(_n, path, overrides)

        muscles = load(None, None).muscles.fascicles
        no_muscles = f"simulation {name!r} runs without fascicles"
        quick = merge(
            spine.quick_overrides(name),
            {"output": {"xdmf": False, "plots": False, "render": False}},
        )
        register(
            name,
            driver_simulation(
                name,
                spine.SpineSimulation,
                load,
                # cce_scale and sigma0 map to MusclesConfig (simulations/spine/config.py).
                parameters={
                    **disc_parameters("materials"),
                    **(
                        {"cce_scale": ("muscles.cce_scale",), "sigma0": ("muscles.sigma0",)}
                        if muscles
                        else {}
                    ),
                },
                unavailable={} if muscles else {"cce_scale": no_muscles, "sigma0": no_muscles},
                default_quantities=(
                    *(f"idp_{d}_MPa" for d in DISCS),
                    *((f"muscle_{v}_N" for v in VERTEBRAE) if muscles else ()),
                    # Summed force per muscle group (summary.json), issue 6.
                    *((f"muscle_force_per_group.{g}.force_N" for g in groups)
                      if muscles else ()),
                ),
                quick=quick,
                study={"output": {"plots": False, "render": False}},
                refine={"time": {"newton_fast": 1000, "newton_slow": 1000}},
                levels=dict(MESH_LEVELS),
            ),
        )


#: Simulations of this package registered on first use (keeps ``import spine_fenicsx.studies``
#: free of dolfinx, so that PETSc options can be set before PETSc starts).
_BUILTIN: dict[str, Callable[[], None]] = {
    ISOLATED_DISC: _register_isolated_disc,
    **{n: _register_spine for n in SPINE_PROTOCOLS},
}

__all__ = [
    "SIMULATION_MODULES",
    "STANDARD_PARAMETERS",
    "Case",
    "CaseResult",
    "Simulation",
    "available_simulations",
    "disc_parameters",
    "driver_simulation",
    "get_path",
    "get_simulation",
    "parse_assignments",
    "parse_value",
    "register",
    "run_cases",
    "set_path",
    "summary_quantities",
]
