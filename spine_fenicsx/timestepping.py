"""Adaptive backward-Euler time stepping that recovers from failed steps.

The stepper advances a model that provides ``set_time``, ``solve_step``, ``check_state``,
``commit`` and ``restore`` (see :class:`spine_fenicsx.poro.PoroModel`). Rules:

- milestones (phase ends, output times) are hit exactly;
- dt grows by ``grow`` after a solve with at most ``newton_fast`` Jacobian factorisations (Newton
  iterations with ``solver.method = "newton"``) and shrinks by ``cut`` after one with at least
  ``newton_slow``;
- a step that does not converge, or converges to an inadmissible state (J <= 0, J below the solid
  fraction, NaN), is rejected: the state is restored bit-for-bit to the last converged step, dt is
  cut and the step is retried;
- below ``dt_min`` (or after ``max_retries`` consecutive cuts) the run stops cleanly: everything
  accepted so far has already been written by the ``on_step`` callback, and a
  :class:`StepperStopped` result says why.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from spine_fenicsx.config import TimeConfig
from spine_fenicsx.solver import SolveRecord


class Steppable(Protocol):
    """What the stepper needs from a model."""

    def set_time(self, t: float, dt: float) -> None: ...  # noqa: D102

    def solve_step(self) -> SolveRecord: ...  # noqa: D102

    def check_state(self) -> Any: ...  # noqa: D102

    def commit(self) -> None: ...  # noqa: D102

    def restore(self) -> None: ...  # noqa: D102


@dataclass
class StepInfo:
    """One accepted step."""

    index: int
    t: float
    dt: float
    iterations: int
    residual: float
    retries: int
    wall_time: float
    phase: str = ""
    #: Jacobian factorisations of the step (solver.method "reuse"; = iterations for "newton").
    factorizations: int = -1
    #: Factorisations of the rigid-vertebra predictor's reduced system (``solver.predictor``;
    #: not counted in ``factorizations`` nor by the dt control).
    predictor_factorizations: int = 0
    #: The step size the stepper will try next (what a checkpoint must store to resume exactly).
    next_dt: float = math.nan
    #: The protocol time done and the ETA, for the end of the step line (set by the driver's
    #: run loop, :class:`spine_fenicsx.runlog.Progress`; empty when there is none).
    progress: str = ""

    @property
    def effort(self) -> int:
        """What the dt control counted for this step: factorisations, or iterations if unset."""
        return self.factorizations if self.factorizations >= 0 else self.iterations

    def line_end(self) -> str:
        """``"  | <progress>"`` for the end of a step line, or nothing."""
        return f"  | {self.progress}" if self.progress else ""


@dataclass
class RunResult:
    """Outcome of :meth:`AdaptiveStepper.run`."""

    completed: bool
    t_end: float
    steps: list[StepInfo] = field(default_factory=list)
    rejected: int = 0
    message: str = ""
    #: Stopped on purpose (``time.max_steps``, ``time.max_wall_time`` or a signal): the run can
    #: be resumed.
    interrupted: bool = False
    #: The signal (SIGINT, SIGTERM) that interrupted the run, or 0.
    signal: int = 0

    @property
    def newton_iterations(self) -> int:
        """Total Newton iterations of the accepted steps."""
        return sum(s.iterations for s in self.steps)

    @property
    def factorizations(self) -> int:
        """Total Jacobian factorisations of the accepted steps."""
        return sum(s.effort for s in self.steps)

    @property
    def predictor_factorizations(self) -> int:
        """Total factorisations of the rigid-vertebra predictor in the accepted steps."""
        return sum(s.predictor_factorizations for s in self.steps)


class StepperStopped(RuntimeError):
    """Raised by :meth:`AdaptiveStepper.run` with ``raise_on_stop=True`` when dt < dt_min."""

    def __init__(self, result: RunResult) -> None:
        super().__init__(result.message)
        self.result = result


class AdaptiveStepper:
    """Advance ``model`` from ``t_start`` to ``t_end`` through ``milestones``.

    Args:
        model: a :class:`Steppable`.
        cfg: time-step settings.
        on_step: called after each accepted step with its :class:`StepInfo` (write output here).
        log: called with one progress line per accepted or rejected step (rank 0 prints it).
        phase_of: optional map t -> phase name for progress lines.
        log_verbose: called with one line per Newton iteration of every attempted step
            (its residual norm; ``spine-fenicsx run --verbose``), or None.
    """

    def __init__(
        self,
        model: Steppable,
        cfg: TimeConfig,
        on_step: Callable[[StepInfo], None] | None = None,
        log: Callable[[str], None] | None = None,
        phase_of: Callable[[float], str] | None = None,
        dt_max_of: Callable[[float], float] | None = None,
        stop_check: Callable[[], int] | None = None,
        log_verbose: Callable[[str], None] | None = None,
    ) -> None:
        self.model = model
        self.cfg = cfg
        self.on_step = on_step
        self.log = log or (lambda _s: None)
        self.phase_of = phase_of or (lambda _t: "")
        self.dt_max_of = dt_max_of or (lambda _t: cfg.dt_max)
        #: Collective: a signal number when the run must stop now (after a step), else 0.
        self.stop_check = stop_check
        self.log_verbose = log_verbose
        self.dt = cfg.dt_initial
        self.index = 0

    def _signalled(self, result: RunResult, t: float) -> bool:
        """Record a stop requested by a signal (collective check); True if there is one."""
        import signal as _signal

        sig = self.stop_check() if self.stop_check is not None else 0
        if not sig:
            return False
        result.interrupted = True
        result.signal = sig
        result.message = (f"interrupted at t = {t:.6g} s by {_signal.Signals(sig).name} "
                          "(after the last accepted step)")
        self.log(result.message)
        return True

    def _interrupt(self, steps: int, wall: float) -> str:
        """Why to stop now on purpose (``max_steps``/``max_wall_time``), or ''."""
        cfg = self.cfg
        if cfg.max_steps and steps >= cfg.max_steps:
            return f"time.max_steps = {cfg.max_steps} steps done in this invocation"
        if cfg.max_wall_time and wall >= cfg.max_wall_time:
            return f"time.max_wall_time = {cfg.max_wall_time:g} s reached ({wall:.0f} s)"
        return ""

    def run(
        self,
        t_start: float,
        t_end: float,
        milestones: Sequence[float] = (),
        raise_on_stop: bool = False,
    ) -> RunResult:
        """Step to ``t_end``; return a :class:`RunResult` (completed or stopped, with why)."""
        cfg = self.cfg
        eps = 1e-12 * max(1.0, abs(t_end))
        marks = sorted({m for m in milestones if t_start + eps < m < t_end - eps} | {t_end})
        t = t_start
        result = RunResult(completed=False, t_end=t_start)
        retries = 0
        wall0 = time.perf_counter()
        while t < t_end - eps:
            next_mark = next(m for m in marks if m > t + eps)
            dt = min(self.dt, self.dt_max_of(t), next_mark - t)
            # Avoid a sliver step just before a milestone: stretch to it if within 1 % of dt.
            if next_mark - (t + dt) < 0.01 * dt:
                dt = next_mark - t
            t_new = next_mark if abs(t + dt - next_mark) <= eps else t + dt
            self.model.set_time(t_new, dt)
            w0 = time.perf_counter()
            rec = self.model.solve_step()
            # The effort of a step is its number of Jacobian factorisations (= Newton
            # iterations for solver.method "newton"; chord updates of "reuse" cost ~1/25).
            effort = getattr(rec, "effort", rec.iterations)
            pred = getattr(rec, "predictor_factorizations", 0)  # solver.predictor "rigid"
            if self.log_verbose is not None:
                self.log_verbose(f"    step to t = {t_new:.6g} s (dt = {dt:.4g} s): "
                                 f"{rec.reason_name}, {rec.wall_time:.1f} s, "
                                 f"{effort} factorisations, "
                                 f"{rec.rejected} updates thrown away"
                                 + (f", rigid predictor {pred} factorisations and "
                                    f"{rec.predictor_updates} updates from a rigid-part |R| of "
                                    f"{rec.predictor_residual:.4e} "
                                    "(the full |R| after it is line 1 below)"
                                    if pred else ""))
                for k, r in enumerate(rec.residual_norms):
                    self.log_verbose(f"      Newton {k:2d}  |R| = {r:.4e}")
            check = self.model.check_state() if rec.converged else None
            if rec.converged and check is not None and check.ok:
                self.model.commit()
                self.index += 1
                info = StepInfo(
                    index=self.index,
                    t=t_new,
                    dt=dt,
                    iterations=rec.iterations,
                    residual=rec.residual_norms[-1] if rec.residual_norms else math.nan,
                    retries=retries,
                    wall_time=time.perf_counter() - w0,
                    phase=self.phase_of(t_new),
                    factorizations=effort,
                    predictor_factorizations=pred,
                )
                result.steps.append(info)
                result.t_end = t_new
                t = t_new
                retries = 0
                if effort <= cfg.newton_fast:
                    self.dt = min(dt * cfg.grow, cfg.dt_max) if dt >= self.dt * 0.999 else self.dt
                elif effort >= cfg.newton_slow:
                    self.dt = max(dt * cfg.cut, cfg.dt_min)
                info.next_dt = self.dt
                if self.on_step is not None:
                    self.on_step(info)
                if t < t_end - eps and self._signalled(result, t):
                    return result
                why_stop = self._interrupt(len(result.steps), time.perf_counter() - wall0)
                if why_stop and t < t_end - eps:
                    result.interrupted = True
                    result.message = f"interrupted at t = {t:.6g} s: {why_stop}"
                    self.log(result.message)
                    return result
                continue
            # Rejected: restore the last converged state, cut dt and retry.
            why = rec.message if check is None else check.message
            self.model.restore()
            result.rejected += 1
            retries += 1
            self.dt = dt * cfg.cut
            self.log(f"  step to t = {t_new:.6g} s rejected ({why}); dt -> {self.dt:.4g} s")
            if self._signalled(result, t):
                return result
            if self.dt < cfg.dt_min or retries > cfg.max_retries:
                result.message = (
                    f"stopped at t = {t:.6g} s: the step to t = {t_new:.6g} s failed ({why}) and "
                    f"dt = {self.dt:.4g} s fell below dt_min = {cfg.dt_min:.4g} s"
                    if self.dt < cfg.dt_min
                    else f"stopped at t = {t:.6g} s after {retries} consecutive rejected steps "
                    f"(last: {why})"
                )
                self.log(result.message)
                if raise_on_stop:
                    raise StepperStopped(result)
                return result
        result.completed = True
        return result
