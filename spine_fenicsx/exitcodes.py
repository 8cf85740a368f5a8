"""The exit codes of ``spine-fenicsx`` (one table: ``--help``, the README and the driver use it)."""

from __future__ import annotations

import signal

DONE = 0
SOLVER = 1
INPUT = 2
LIMIT = 3
SIGINT = 128 + signal.SIGINT  # 130
SIGTERM = 128 + signal.SIGTERM  # 143

EXIT_CODES: dict[int, str] = {
    DONE: "completed",
    SOLVER: "stopped by the solver (dt below dt_min; results so far are kept) or an internal "
    "error",
    INPUT: "bad input (configuration, run folder, checkpoint, PETSc option, mesh option), "
    "before meshing",
    LIMIT: "interrupted by --max-steps / --max-wall-time (continue with --resume)",
    SIGINT: "interrupted by Ctrl-C / SIGINT (continue with --resume)",
    SIGTERM: "interrupted by SIGTERM (continue with --resume)",
}


def help_text() -> str:
    """The table as ``--help`` shows it."""
    return "exit codes:\n" + "\n".join(f"  {k:3d}  {v}" for k, v in EXIT_CODES.items())
