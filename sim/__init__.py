"""The simulated testbed (paper sections II-III): tube worlds, the snake, the concertina gait.

Only `proprioslam.cli`'s `record`/`sweep` import this package, lazily: the estimator never does.
"""

from sim.gait import GaitConfig
from sim.tube import Tube, TubeConfig, arc_tube, generate_tube
from sim.world import Sample, SimConfig, SimResult, anchor_slip, simulate, simulate_tube

__all__ = [
    "GaitConfig",
    "Sample",
    "SimConfig",
    "SimResult",
    "Tube",
    "TubeConfig",
    "anchor_slip",
    "arc_tube",
    "generate_tube",
    "simulate",
    "simulate_tube",
]
