"""r4_client: write a controller for r4 in Python, running as its own process on r4's
iceoryx2 bus exactly like the built-in ``r4-controller`` (see :mod:`r4_client.controller`).

Modules: :mod:`~r4_client.samples` (the bus's sample layouts), :mod:`~r4_client.services`
(service names and QoS), :mod:`~r4_client.bus` (the iceoryx2 layer),
:mod:`~r4_client.controller` (the host loop), :mod:`~r4_client.env` (the contract with
``r4-controller``), :mod:`~r4_client.model` (J_m and H), :mod:`~r4_client.systemd`
(READY=1, STOPPING=1), :mod:`~r4_client.params` (live gains), :mod:`~r4_client.control`
(stop, reset and status of the driver, as ``r4 stop``/``r4 reset``),
:mod:`~r4_client.schema_check` (the mirrors against ``r4 schema --json``) and the example law
:mod:`r4_client.examples.pd`.
"""

from .bus import BusError, RoleTaken
from .controller import (
    CommandRefused,
    Controller,
    ControllerError,
    ReferenceWindow,
    Tick,
)
from .env import ControllerEnv, EnvError, from_environment
from .params import Gain, GainError, Gains

__version__ = "0.1.0"

__all__ = [
    "BusError",
    "CommandRefused",
    "Controller",
    "ControllerEnv",
    "ControllerError",
    "EnvError",
    "Gain",
    "GainError",
    "Gains",
    "ReferenceWindow",
    "RoleTaken",
    "Tick",
    "from_environment",
]
