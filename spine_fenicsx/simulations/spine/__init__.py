"""The L3-S1 spine simulations: standing, standing-no-muscles, night-rest, standing-after-rest, rom.

The geometry (``spine_fenicsx.geometry``) gives the tagged mesh, the landmarks and the fascicle and
ligament tables; this module puts together (docs/model.md §2–§7):

- the osmo-poro-hyperelastic discs (NP, AF with the annulus fibre field, CEP) and elastic bone and
  facet cartilage (:class:`~spine_fenicsx.poro.PoroModel`);
- fixed: the lower face of the L5/S1 disc (S1 endplate), the bottom of S1 and the S1 upper facets;
  drainage p = 0 on the outer annulus and on the CEP-bone interfaces;
- the 46 fascicles and the ligament lines as line elements (distributing patch couplings on the
  bone surface; fixed pelvic, sacral and femoral points; the LTpTh thoracic point carried by L3);
- frictionless penalty contact of the facet cartilage (switchable);
- the upper-body gravity loads (``spine_fenicsx.loads``) as dead forces on rigid-fit couplings of
  the vertebral bodies (:mod:`spine_fenicsx.point_loads`), ramped linearly.

Protocols are data (``configs/<name>.toml``): an optional free-swelling rest, then an optional
load ramp and hold. ``standing-after-rest`` restarts from the checkpoint that ``night-rest`` wrote.
The Donnan pressure is switched on at t = 0 as a step from the reference state (docs/model.md §4.3).

Units: mm, N, MPa, s.

The package: :mod:`.config` (sections, protocols, layering), :mod:`.model` (:class:`SpineModel`),
:mod:`.run` (:class:`SpineSimulation`, :func:`run_simulation`); the run loop, resume rules and
checkpoints are shared with the isolated disc (:mod:`~spine_fenicsx.simulations.driver`,
:mod:`~spine_fenicsx.simulations.resume`, :mod:`~spine_fenicsx.simulations.spine_checkpoint`).
"""

from spine_fenicsx.simulations.spine.config import *  # noqa: F403
from spine_fenicsx.simulations.spine.config import _from_data  # noqa: F401
from spine_fenicsx.simulations.spine.model import *  # noqa: F403
from spine_fenicsx.simulations.spine.run import *  # noqa: F403
from spine_fenicsx.simulations.spine.run import _main_rotation  # noqa: F401
