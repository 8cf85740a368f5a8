"""Mesh partitioning with shared-facet ghosts.

Interior-facet integrals (``dS``) over tagged interfaces, e.g. the mean displacement of the
CEP-bone interfaces that gives the disc height, need the cells on both sides of every facet on
the rank that owns the facet: dolfinx refuses them otherwise ("Cannot compute interior facet
integral over interprocess facet"). Every mesh of this package is therefore created with
``GhostMode.shared_facet``. Whether the default ghost mode works depends on where the
partitioner happens to cut: on 2 ranks the 30.8k-cell spine mesh (now the level ``default``)
happened to pass, a 38k-cell one (size factor 1.4 of the earlier sizes) did not.
"""

from __future__ import annotations

from typing import Any

from spine_fenicsx import _compat  # noqa: F401

# isort: split

import dolfinx.graph  # noqa: E402
import dolfinx.mesh  # noqa: E402


def shared_facet_partitioner() -> Any:
    """A cell partitioner that ghosts the cells across every process-boundary facet."""
    return dolfinx.mesh.create_cell_partitioner(
        dolfinx.graph.partitioner(), dolfinx.mesh.GhostMode.shared_facet, 2
    )
