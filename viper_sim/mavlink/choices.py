"""The allowed values of the MAVLink side, each defined once: the mission schema, the library's checks
and the commands' ``choices`` read them from here (this module imports nothing, so the mission schema
can name them without loading the MAVLink stack)."""

from __future__ import annotations

from typing import Literal, get_args

# what simulated vehicles present themselves as (flight modes, HEARTBEAT autopilot); mission vehicles.autopilot
VehicleAutopilot = Literal["px4", "ardupilot"]
VEHICLE_AUTOPILOTS: tuple[str, ...] = get_args(VehicleAutopilot)

# the physics behind simulated vehicles; mission vehicles.model, ``viper-sim vehicle --model``
VehicleModel = Literal["kinematic", "mujoco"]
VEHICLE_MODELS: tuple[str, ...] = get_args(VehicleModel)

# how a mission's team is placed on the vehicles at connection (mavlink/align.py); mission vehicles.align
AlignMethod = Literal["starts", "vehicles", "origin"]
ALIGN_METHODS: tuple[str, ...] = get_args(AlignMethod)

# how the hand-off flies a plan (mavlink/handoff.py); mission vehicles.mode
HandoffMode = Literal["offboard", "mission"]
HANDOFF_MODES: tuple[str, ...] = get_args(HandoffMode)

# the firmware a HIL bridge flies (motor maps, ``viper-sim hil --autopilot``)
HilAutopilot = Literal["px4", "ardupilot", "betaflight"]
HIL_AUTOPILOTS: tuple[str, ...] = get_args(HilAutopilot)
