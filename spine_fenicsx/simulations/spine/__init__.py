"""The L3-S1 spine simulations: standing, standing-no-muscles, night-rest, standing-after-rest, rom.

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
