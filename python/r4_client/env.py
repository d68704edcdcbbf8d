"""The contract between ``r4-controller`` and an external controller program.

A controller file ``controllers/NAME.toml`` with ``law = "external"`` and a ``command`` makes
``r4-controller --name NAME`` exec that command with these variables set (the same contract
holds for a controller written in Rust):

============================  ============================================================
``R4_NAMESPACE``              the stack's namespace (default ``r4``, as for every process)
``R4_CONTROLLER``             the instance name (``NAME``)
``R4_DT``                     the control period Δt, s (robot.toml ``[limits] dt_s``)
``R4_POLL_US``                how long to poll before blocking on the critical path, µs
``R4_LOCKSTEP_TIMEOUT_MS``    lockstep: how long a silent generator is waited for, ms
``R4_ROBOT_JSON``             ``{"geometry": {"r_b", "r_tp", "l", "forearm"}, "m_tot",
                              "i_tot", "torque_nm", "dt_s"}``: the design model
``R4_PARAMS_JSON``            the ``[params]`` table of the controller file, as an object
``R4_TUNABLE_JSON``           its ``[tunable]`` table, ``{"kp": [min, max]}``: bounds of
                              live changes of the program's gains (optional)
============================  ============================================================

``--namespace`` and ``--name`` on the command line override the first two.
"""

import argparse
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from . import services

ENV_NAMESPACE = "R4_NAMESPACE"
ENV_CONTROLLER = "R4_CONTROLLER"
ENV_DT = "R4_DT"
ENV_POLL_US = "R4_POLL_US"
ENV_LOCKSTEP_TIMEOUT_MS = "R4_LOCKSTEP_TIMEOUT_MS"
ENV_ROBOT_JSON = "R4_ROBOT_JSON"
ENV_PARAMS_JSON = "R4_PARAMS_JSON"
ENV_TUNABLE_JSON = "R4_TUNABLE_JSON"

#: The variables a controller cannot run without (R4_NAMESPACE defaults to "r4").
REQUIRED = (
    ENV_CONTROLLER,
    ENV_DT,
    ENV_POLL_US,
    ENV_LOCKSTEP_TIMEOUT_MS,
    ENV_ROBOT_JSON,
    ENV_PARAMS_JSON,
)


class EnvError(Exception):
    """The environment does not describe a controller instance."""


@dataclass(frozen=True)
class Geometry:
    """Geometry of the robot, metres (robot.toml ``[geometry]``)."""

    r_b: float
    r_tp: float
    l: float
    forearm: float


@dataclass(frozen=True)
class RobotParams:
    """What ``R4_ROBOT_JSON`` carries: geometry, design masses, torque limit and Δt."""

    geometry: Geometry
    m_tot: float
    i_tot: float
    torque_nm: float
    dt_s: float


@dataclass(frozen=True)
class ControllerEnv:
    """One controller instance's settings, from the environment and the command line."""

    namespace: str
    name: str
    dt: float
    poll_us: float
    lockstep_timeout_ms: float
    robot: RobotParams
    params: Dict[str, Any] = field(default_factory=dict)
    #: ``[tunable]``: bounds of live changes by key, ``(min, max)``.
    tunable: Dict[str, Tuple[float, float]] = field(default_factory=dict)
    #: Command-line arguments not taken by r4_client, for the law's own use.
    rest: Tuple[str, ...] = ()

    def param(self, key: str) -> float:
        """A number of ``[params]``; EnvError naming the key when it is absent or no number."""
        if key not in self.params:
            raise EnvError(
                f"controller {self.name}: [params] has no `{key}` "
                f"(it has: {', '.join(sorted(self.params)) or 'nothing'})"
            )
        v = self.params[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise EnvError(f"controller {self.name}: [params] {key} = {v!r} is not a finite number")
        return float(v)


def _number(text: str, var: str, positive: bool = True) -> float:
    try:
        v = float(text)
    except ValueError:
        raise EnvError(f"{var}={text!r} is not a number") from None
    if not math.isfinite(v) or (positive and v <= 0.0) or v < 0.0:
        raise EnvError(f"{var}={text!r} must be a finite {'positive ' if positive else ''}number")
    return v


def _json_object(text: str, var: str) -> Dict[str, Any]:
    try:
        v = json.loads(text)
    except json.JSONDecodeError as e:
        raise EnvError(f"{var} is not JSON: {e}") from None
    if not isinstance(v, dict):
        raise EnvError(f"{var} must be a JSON object, not {type(v).__name__}")
    return v


def tunable_from_json(text: str) -> Dict[str, Tuple[float, float]]:
    """Parses ``R4_TUNABLE_JSON``: each key's ``[min, max]``, finite and in order."""
    out = {}
    for k, v in _json_object(text, ENV_TUNABLE_JSON).items():
        ok = (
            isinstance(v, list)
            and len(v) == 2
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            and all(math.isfinite(x) for x in v)
            and v[0] <= v[1]
        )
        if not ok:
            raise EnvError(f"{ENV_TUNABLE_JSON}: {k} = {v!r} is not [min, max] with min ≤ max")
        out[k] = (float(v[0]), float(v[1]))
    return out


def robot_from_json(text: str) -> RobotParams:
    """Parses ``R4_ROBOT_JSON``; EnvError naming the missing or bad key."""
    v = _json_object(text, ENV_ROBOT_JSON)

    def num(obj: Mapping[str, Any], key: str, where: str) -> float:
        x = obj.get(key)
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise EnvError(f"{ENV_ROBOT_JSON}: {where}{key} = {x!r} is not a finite number")
        return float(x)

    g = v.get("geometry")
    if not isinstance(g, dict):
        raise EnvError(f'{ENV_ROBOT_JSON} has no "geometry" object')
    return RobotParams(
        geometry=Geometry(*(num(g, k, "geometry.") for k in ("r_b", "r_tp", "l", "forearm"))),
        m_tot=num(v, "m_tot", ""),
        i_tot=num(v, "i_tot", ""),
        torque_nm=num(v, "torque_nm", ""),
        dt_s=num(v, "dt_s", ""),
    )


def from_environment(
    argv: Optional[Sequence[str]] = None, environ: Optional[Mapping[str, str]] = None
) -> ControllerEnv:
    """Reads the contract from ``environ`` (default ``os.environ``) and ``argv`` (default
    ``sys.argv[1:]``). Raises EnvError listing every missing variable."""
    environ = os.environ if environ is None else environ
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--namespace")
    parser.add_argument("--name")
    args, rest = parser.parse_known_args(argv)
    name = args.name or environ.get(ENV_CONTROLLER)
    missing: List[str] = [
        v for v in REQUIRED if v not in environ and not (v == ENV_CONTROLLER and name)
    ]
    if missing:
        raise EnvError(
            f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} not set: "
            "start this controller with `r4-controller --name NAME` (a controllers/NAME.toml "
            'with law = "external" and this command), or set '
            f"{', '.join(REQUIRED)} (and {ENV_NAMESPACE}) yourself"
        )
    namespace = args.namespace or environ.get(ENV_NAMESPACE) or services.DEFAULT_NAMESPACE
    try:
        services.validate_namespace(namespace)
    except ValueError as e:
        raise EnvError(str(e)) from None
    robot = robot_from_json(environ[ENV_ROBOT_JSON])
    dt = _number(environ[ENV_DT], ENV_DT)
    if abs(dt - robot.dt_s) > 1e-12 * dt:
        raise EnvError(f"{ENV_DT}={dt} differs from {ENV_ROBOT_JSON}'s dt_s = {robot.dt_s}")
    return ControllerEnv(
        namespace=namespace,
        name=name,
        dt=dt,
        poll_us=_number(environ[ENV_POLL_US], ENV_POLL_US, positive=False),
        lockstep_timeout_ms=_number(environ[ENV_LOCKSTEP_TIMEOUT_MS], ENV_LOCKSTEP_TIMEOUT_MS),
        robot=robot,
        params=_json_object(environ[ENV_PARAMS_JSON], ENV_PARAMS_JSON),
        tunable=tunable_from_json(environ.get(ENV_TUNABLE_JSON, "{}")),
        rest=tuple(rest),
    )
