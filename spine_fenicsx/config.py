"""Validated, frozen configuration loaded from TOML.

Every field of every section is declared once with its type, default, unit and allowed range
(:func:`param`). Loading rejects unknown keys, wrong types and out-of-range values with a
:class:`ConfigError` that names the field (``time.dt_min``), the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def param(
    default: Any = dataclasses.MISSING,
    *,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple | None = None,
    doc: str = "",
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """Declare a config field with its unit and allowed range."""
    meta = {"unit": unit, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "doc": doc}
    if default_factory is not dataclasses.MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


def _allowed(meta: dict) -> str:
    parts = []
    if meta.get("gt") is not None:
        parts.append(f"> {meta['gt']}")
    if meta.get("ge") is not None:
        parts.append(f">= {meta['ge']}")
    if meta.get("lt") is not None:
        parts.append(f"< {meta['lt']}")
    if meta.get("le") is not None:
        parts.append(f"<= {meta['le']}")
    if meta.get("choices") is not None:
        parts.append("one of " + ", ".join(repr(c) for c in meta["choices"]))
    s = " and ".join(parts)
    if meta.get("unit"):
        s += f" (unit: {meta['unit']})"
    return s


def check_range(name: str, value: Any, meta: dict) -> None:
    """Raise ConfigError if ``value`` violates the range in ``meta``."""
    if meta.get("choices") is not None and value not in meta["choices"]:
        raise ConfigError(f"{name} = {value!r} is not allowed: expected {_allowed(meta)}")
    if isinstance(value, int | float) and not isinstance(value, bool):
        bad = not math.isfinite(float(value))
        bad |= meta.get("gt") is not None and not value > meta["gt"]
        bad |= meta.get("ge") is not None and not value >= meta["ge"]
        bad |= meta.get("lt") is not None and not value < meta["lt"]
        bad |= meta.get("le") is not None and not value <= meta["le"]
        if bad:
            raise ConfigError(f"{name} = {value!r} is out of range: expected {_allowed(meta)}")


def _coerce(name: str, value: Any, tp: Any) -> Any:
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(name, value, a)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{name}: bad value {value!r}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{name} must be a table, got {type(value).__name__} {value!r}")
        return from_dict(tp, value, name)  # type: ignore[arg-type]
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{name} must be an array, got {type(value).__name__} {value!r}")
        args = typing.get_args(tp)
        inner = args[0] if args else Any
        return tuple(_coerce(f"{name}[{i}]", v, inner) for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{name} must be a table, got {type(value).__name__} {value!r}")
        _, vt = typing.get_args(tp) or (str, Any)
        return {k: _coerce(f"{name}.{k}", v, vt) for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name} must be a number, got {type(value).__name__} {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {type(value).__name__} {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: dict, prefix: str = "") -> T:
    """Build the frozen dataclass ``cls`` from a dict, validating every field."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = prefix or "the top level"
        raise ConfigError(
            f"unknown key(s) {', '.join(repr(k) for k in unknown)} in {where}; "
            f"allowed: {', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, f in fields.items():
        full = f"{prefix}.{name}" if prefix else name
        if name in data:
            raw = data[name]
            if (isinstance(raw, dict) and dataclasses.is_dataclass(hints[name])
                    and f.default_factory is not dataclasses.MISSING):
                # A partial table overrides only the keys it names, over this field's own
                # default (e.g. the isolated disc's [time] dt_initial = 5 s), not over the
                # section class's defaults.
                raw = merge(to_dict(f.default_factory()), raw)
            value = _coerce(full, raw, hints[name])
            check_range(full, value, dict(f.metadata))
            kwargs[name] = value
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{full} is required ({_allowed(dict(f.metadata))})")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        validate(prefix)
    return obj


def to_dict(obj: Any) -> Any:
    """Plain-dict form of a config dataclass (for TOML/JSON provenance)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def load_toml(path: str | Path) -> dict:
    """Read a TOML file, with a clear error if it is missing or malformed."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {e}") from e


def merge(base: dict, override: dict) -> dict:
    """Recursive dict merge: values of ``override`` win."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def dumps_toml(data: dict) -> str:
    """Minimal TOML writer for the plain dicts produced by :func:`to_dict`."""

    def fmt(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if v is None:
            return '"none"'
        raise TypeError(type(v))

    lines: list[str] = []

    def emit(table: dict, name: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        tables = {k: v for k, v in table.items() if isinstance(v, dict)}
        if name and scalars:
            lines.append(f"[{name}]")
        for k, v in scalars.items():
            if v is None:
                continue
            lines.append(f"{k} = {fmt(v)}")
        if scalars:
            lines.append("")
        for k, v in tables.items():
            emit(v, f"{name}.{k}" if name else k)

    emit(data, "")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Sections shared by the simulations
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TimeConfig:
    """Adaptive backward-Euler time stepping (s)."""

    dt_initial: float = param(1.0, unit="s", gt=0)
    dt_min: float = param(1e-3, unit="s", gt=0)
    dt_max: float = param(3600.0, unit="s", gt=0)
    grow: float = param(1.5, gt=1, le=4, doc="dt factor after a fast Newton solve")
    cut: float = param(0.5, gt=0, lt=1, doc="dt factor after a failed step")
    newton_fast: int = param(4, ge=1, doc="grow dt when a step takes at most this many Jacobian factorisations")
    newton_slow: int = param(8, ge=1, doc="shrink dt when a step takes at least this many Jacobian factorisations")
    max_retries: int = param(12, ge=0, doc="consecutive cut-backs before giving up")
    max_steps: int = param(
        0, ge=0, doc="interrupt (resumably) after this many accepted steps in one invocation; 0: no limit"
    )
    max_wall_time: float = param(
        0.0, unit="s", ge=0, doc="interrupt (resumably) after this wall time; 0: no limit"
    )

    def validate(self, prefix: str) -> None:  # noqa: D102
        p = f"{prefix}." if prefix else ""
        if self.dt_min > self.dt_initial:
            raise ConfigError(
                f"{p}dt_min = {self.dt_min} exceeds {p}dt_initial = {self.dt_initial}"
            )
        if self.dt_initial > self.dt_max:
            raise ConfigError(
                f"{p}dt_initial = {self.dt_initial} exceeds {p}dt_max = {self.dt_max}"
            )


#: Nonlinear methods of ``[solver] method`` (spine_fenicsx.solver, docs/model.md §6.3).
SOLVER_METHODS = ("reuse", "newton")

#: ``reuse``: keep the factorisation after an update that cut the residual to at most this fraction
#: (the next update is a chord step with the kept Jacobian); otherwise factorise again. A chord
#: step costs a residual and a triangular solve, about 1/25 of an assembly plus factorisation on
#: the spine meshes (benchmarks/bench_solver.py), so even a halving of the residual pays.
REUSE_CONTRACTION = 0.5

#: Predictors of ``[solver] predictor`` (spine_fenicsx.solver, docs/model.md §6.3).
SOLVER_PREDICTORS = ("rigid", "none")
#: The Jacobian the ``rigid`` predictor assembles (``[solver] predictor_jacobian``): the residual's
#: without the bone it holds rigid (the default since 2026-12-24), or the full one.
PREDICTOR_JACOBIANS = ("soft-tissue", "full")
#: Predictor ``rigid``: the rigid-vertebra solve stops at this fraction of its first residual
#: (force and moment of each vertebra and the soft-tissue rows). It only sets where the full
#: updates start from, not the converged state, which meets the solver's own tolerances.
PREDICTOR_RTOL = 1e-3
#: ``[solver] keep_factorisations_max_dofs``: keeping both factorisations saves 18 % of the
#: solve time of the four simulations at 150,261 dofs (default mesh) but only 2 % at 452,188
#: (finer), for 17-24 % more peak memory per rank (README, "Solver"; 2 ranks, AMD EPYC,
#: 2026-12-24). The bound lies between those two meshes: coarse and default keep, fine and the
#: finer levels free (on fine, 254,221 dofs, keeping saved 3 % for 19 % more memory, measured
#: after the bound was set: README, "Solver").
KEEP_FACTORISATIONS_MAX_DOFS = 200_000


@dataclass(frozen=True)
class SolverConfig:
    """Nonlinear solver options; ``petsc`` overrides the defaults in ``spine_fenicsx.solver``."""

    prefix: str = param("spine_")
    method: str = param(
        "reuse", choices=SOLVER_METHODS,
        doc="nonlinear method: 'reuse' keeps the LU factorisation while it contracts fast "
            "(default); 'newton' factorises every iteration (release 1, the benchmark baseline)",
    )
    reuse_contraction: float = param(
        REUSE_CONTRACTION, gt=0, lt=1,
        doc="method 'reuse': keep the factorisation after an update that cut the residual to at "
            "most this fraction of what it was",
    )
    rotation_correction: bool = param(
        True,
        doc="method 'reuse', spine model: before each Newton update, turn the fitted rigid "
            "rotation of each vertebra's update into a finite one (fewer factorisations; "
            "docs/model.md §6.3); false: plain updates",
    )
    predictor: str = param(
        "rigid", choices=SOLVER_PREDICTORS,
        doc="method 'reuse', spine model with deformable bone: 'rigid' first solves each step "
            "with the vertebrae held rigid (a reduced system, cheap to factorise), then with "
            "the full system from there (docs/model.md §6.3); 'none': the full system only",
    )
    predictor_rtol: float = param(
        PREDICTOR_RTOL, gt=0, lt=1,
        doc="predictor 'rigid': stop the rigid-vertebra solve at this fraction of its first "
            "residual",
    )
    predictor_jacobian: str = param(
        "soft-tissue", choices=PREDICTOR_JACOBIANS,
        doc="predictor 'rigid': 'soft-tissue' assembles its Jacobian without the bone it holds "
            "rigid (cheaper; docs/model.md §6.3); 'full': with the bone. The converged state "
            "is the same; the path, and so an adaptive time step, can differ",
    )
    keep_factorisations: bool = param(
        True,
        doc="predictor 'rigid': keep the full and the reduced LU factorisation from step to step, "
            "so that MUMPS analyses each matrix pattern once per run instead of once per step "
            "(default; the four simulations 18 % faster on the default mesh, but both "
            "factorisations live at once: 17-24 % more peak memory per rank); false: free "
            "each before the other is made (the peak memory of one full factorisation; only "
            "2 % slower on the finer mesh: the choice for meshes finer than default or near "
            "the machine's memory; see also keep_factorisations_max_dofs)",
    )
    keep_factorisations_max_dofs: int = param(
        KEEP_FACTORISATIONS_MAX_DOFS, ge=0,
        doc="keep_factorisations applies only to systems of at most this many dofs; larger "
            "ones free each factorisation (measured on 2 ranks: keeping saves 18 % of the "
            "solve time at 150,261 dofs for 17-24 % more memory, 2 % at 452,188 dofs for 24 %; "
            "the default keeps on the coarse and default meshes and frees on fine and above); "
            "0: never keep",
    )
    quadrature_degree: int = param(4, ge=1, le=12, doc="quadrature degree of every volume form")
    petsc: dict[str, Any] = param(default_factory=dict)

    def keeps_factorisations(self, dofs: int) -> bool:
        """Whether a system of ``dofs`` unknowns keeps its factorisations from step to step."""
        return self.keep_factorisations and dofs <= self.keep_factorisations_max_dofs


@dataclass(frozen=True)
class OsmoticConfig:
    """Donnan osmotic swelling (docs/model.md §4)."""

    c_bath: float = param(150.0, unit="mM", gt=0, doc="bath (interstitial) salt concentration")
    temperature: float = param(310.0, unit="K", gt=0, doc="body temperature")
    phi: float = param(1.0, gt=0, le=1.5, doc="osmotic coefficient")
    switch: str = param("step", choices=("step", "ramp"), doc="Donnan switch-on at t = 0")
    ramp_time: float = param(0.0, unit="s", ge=0, doc="duration of the switch-on ramp")
