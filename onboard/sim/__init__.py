"""A PX4 v1.16 SITL look-alike (SIH quadrotor) speaking MAVLink 2 over UDP, for tests and
the demo: ``SimulatedAutopilot(SimParams(...), local_port=0, target=("127.0.0.1", port))``.
"""

from onboard.sim.autopilot import SimulatedAutopilot
from onboard.sim.params import PX4_PARAMETERS, SimParams
from onboard.sim.records import CommandRecord, ReceivedSetpoint, SimSnapshot, TriggerRecord

__all__ = [
    "PX4_PARAMETERS",
    "CommandRecord",
    "ReceivedSetpoint",
    "SimParams",
    "SimSnapshot",
    "SimulatedAutopilot",
    "TriggerRecord",
]
