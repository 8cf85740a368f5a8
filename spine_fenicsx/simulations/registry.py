"""The simulations by name: each name is defined here once (free of dolfinx, imported lazily).

``cli``, ``studies`` and ``report`` take the names from here; the driver module of a name is
only imported when that simulation runs, so that ``spine-fenicsx --help``, ``--dry-run`` and the
input checks work (and fail clearly) without loading dolfinx.
"""

from __future__ import annotations

#: The isolated disc (its own driver).
ISOLATED_DISC = "isolated-disc"
#: The four protocols of the spine model, in the order of the main study (scripts/run.sh).
SPINE_PROTOCOLS: tuple[str, ...] = (
    "standing",
    "standing-no-muscles",
    "night-rest",
    "standing-after-rest",
)
#: The range-of-motion benchmark of the passive spine (one run folder per load case).
ROM = "rom"
#: Every spine configuration name (``configs/<name>.toml``).
SPINE_SIMULATIONS: tuple[str, ...] = (*SPINE_PROTOCOLS, ROM)
#: Every name ``spine-fenicsx run`` accepts.
SIMULATIONS: tuple[str, ...] = (ISOLATED_DISC, *SPINE_SIMULATIONS)
#: The module that runs each name.
MODULES: dict[str, str] = {
    ISOLATED_DISC: "spine_fenicsx.simulations.isolated_disc",
    **{n: "spine_fenicsx.simulations.spine" for n in SPINE_PROTOCOLS},
    ROM: "spine_fenicsx.simulations.rom",
}

__all__ = ["ISOLATED_DISC", "MODULES", "ROM", "SIMULATIONS", "SPINE_PROTOCOLS",
           "SPINE_SIMULATIONS"]
