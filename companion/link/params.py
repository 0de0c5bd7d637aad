"""Autopilot parameters: bounded reads by name, the limits that matter, and the mission check.

Contract
--------
On top of :class:`~companion.link.link.Link` (imports it; it never imports this module).

- :func:`read_params` ``(link, names, timeout_s)`` -> ``{name: value}``: one
  PARAM_REQUEST_READ per name (by id, ``param_index`` -1), re-sent for the unanswered ones
  ``retries`` times within ``timeout_s`` host seconds; each PARAM_VALUE is matched by its
  ``param_id``. A parameter the autopilot does not have is *absent* from the result (an
  autopilot answers an unknown name with silence): never an error, never a hang.
- :func:`read_limits` ``(link, timeout_s)`` -> :class:`AutopilotLimits`, read with the
  flavour's names. ArduPilot: ``TKOFF_ALT``, ``AIRSPEED_MIN`` / ``AIRSPEED_MAX`` (older
  firmware: ``ARSPD_FBW_MIN`` / ``ARSPD_FBW_MAX``), ``ROLL_LIMIT_DEG`` (older:
  ``LIM_ROLL_CD``, centidegrees), ``WP_LOITER_RAD`` (its sign is the direction: the radius is
  its magnitude), ``SYSID_THISMAV``; the newer name is asked first and the older one only when
  the newer is absent. PX4 (and generic autopilots, driven like PX4): ``MIS_TAKEOFF_ALT``,
  ``FW_AIRSPD_MIN``, ``FW_AIRSPD_MAX``, ``FW_R_LIM`` (degrees), ``NAV_LOITER_RAD``,
  ``MAV_SYS_ID``. Units: metres, m/s, degrees.
- :func:`check_limits` ``(limits, uav)`` -> warnings, raising :class:`LimitsError` on the
  hard errors; ``uav`` is the mission's :class:`companion.mission.Uav` (plain data).

Hard errors (the mission cannot be flown as planned on this autopilot)
    - ``speed_max_mps`` above the autopilot's maximum airspeed, or ``speed_min_mps`` below
      its minimum: the autopilot clamps the commanded airspeed to its own range, so the TOT
      the team agreed on (Beard et al. 2002, section IV: the coordination functions are
      built over ``[L/V_max, L/V_min]``) would be missed, early or late;
    - ``turn_rate_max_deg_s`` above what the roll limit allows at the mission's top speed,
      ``omega = g tan(phi_max) / V_max`` (a coordinated level turn): the TG's turns at the
      fast end of the range would be flown wider than planned, off the threat-avoiding path.
Warnings (safe: the flight is as planned, but the user should know)
    - a limit the autopilot did not report (not checked);
    - ``TKOFF_ALT`` / ``MIS_TAKEOFF_ALT`` above the mission altitude (the take-off climbs
      above it, then the companion descends to it);
    - a loiter radius smaller than the mission's turn radius at top speed
      (``V_max / omega_max``): the autopilot's own LOITER, which the companion hands back to,
      circles wider than its radius says.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import msgspec

from companion.link.config import LinkError
from companion.link.flavour import Flavour
from companion.link.link import Link
from companion.mission import Uav

__all__ = [
    "LIMIT_PARAMS",
    "AutopilotLimits",
    "LimitsError",
    "check_limits",
    "read_limits",
    "read_params",
    "turn_rate_limit_rad_s",
]

GRAVITY_MPS2 = 9.80665

#: Per flavour, per :class:`AutopilotLimits` field: ``(name, scale to the field's unit)``,
#: newest name first.
LIMIT_PARAMS: dict[Flavour, dict[str, tuple[tuple[str, float], ...]]] = {
    Flavour.ARDUPILOT: {
        "takeoff_alt_m": (("TKOFF_ALT", 1.0),),
        "airspeed_min_mps": (("AIRSPEED_MIN", 1.0), ("ARSPD_FBW_MIN", 1.0)),
        "airspeed_max_mps": (("AIRSPEED_MAX", 1.0), ("ARSPD_FBW_MAX", 1.0)),
        "roll_limit_deg": (("ROLL_LIMIT_DEG", 1.0), ("LIM_ROLL_CD", 0.01)),
        "loiter_radius_m": (("WP_LOITER_RAD", 1.0),),
        "sysid": (("SYSID_THISMAV", 1.0),),
    },
    Flavour.PX4: {
        "takeoff_alt_m": (("MIS_TAKEOFF_ALT", 1.0),),
        "airspeed_min_mps": (("FW_AIRSPD_MIN", 1.0),),
        "airspeed_max_mps": (("FW_AIRSPD_MAX", 1.0),),
        "roll_limit_deg": (("FW_R_LIM", 1.0),),
        "loiter_radius_m": (("NAV_LOITER_RAD", 1.0),),
        "sysid": (("MAV_SYS_ID", 1.0),),
    },
}
LIMIT_PARAMS[Flavour.GENERIC] = LIMIT_PARAMS[Flavour.PX4]


class LimitsError(LinkError):
    """The mission's vehicle limits are outside what the autopilot will fly."""


class AutopilotLimits(msgspec.Struct, frozen=True, kw_only=True):
    """What the autopilot's parameters say of its envelope (None: not reported).

    ``names`` maps each field that was read to the parameter it came from (so messages name
    ``ARSPD_FBW_MAX`` on an older ArduPlane).
    """

    flavour: Flavour
    sysid: int | None = None
    names: dict[str, str] = msgspec.field(default_factory=dict)
    takeoff_alt_m: float | None = None
    airspeed_min_mps: float | None = None
    airspeed_max_mps: float | None = None
    roll_limit_deg: float | None = None
    loiter_radius_m: float | None = None


def read_params(link: Link, names: Iterable[str], timeout_s: float = 2.0, *,
                retries: int = 3) -> dict[str, float]:
    """Read parameters by name; the ones the autopilot did not answer are absent.

    Parameters
    ----------
    link : Link
        A ready link (its flavour decides how integer values are decoded).
    names : iterable of str
        Parameter ids, at most 16 characters each.
    timeout_s : float
        Host seconds for the whole read, shared by ``retries`` rounds: each round
        re-requests the names still unanswered and waits ``timeout_s / retries``. Only a
        missing (or lost) parameter costs the whole of it; answers end the read at once.

    Returns
    -------
    dict
        ``{name: value}`` for every name a PARAM_VALUE answered since the first request.
    """
    wanted = list(dict.fromkeys(names))
    if not wanted:
        return {}
    rounds = max(1, retries)
    first_sent = math.inf
    out: dict[str, float] = {}

    def collect() -> bool:
        for name in wanted:
            got = link.param(name)
            if name not in out and got is not None and got.host_s >= first_sent:
                out[name] = got.value
        return len(out) == len(wanted)

    for _ in range(rounds):
        for name in wanted:
            if name not in out:
                first_sent = min(first_sent, link.request_param(name))
        if link.wait_for(collect, timeout_s / rounds):
            break
    return out


def read_limits(link: Link, timeout_s: float = 2.0) -> AutopilotLimits:
    """The autopilot's :class:`AutopilotLimits`, read with its flavour's names.

    Newer names are read first; an older name is asked only for the fields the newer one left
    unanswered (a second read of at most ``timeout_s``).
    """
    flavour = link.flavour or Flavour.GENERIC
    table = LIMIT_PARAMS[flavour]
    depth = max(len(choices) for choices in table.values())
    values: dict[str, float] = {}
    names: dict[str, str] = {}
    for level in range(depth):
        ask = {field: choices[level] for field, choices in table.items()
               if field not in values and level < len(choices)}
        if not ask:
            break
        got = read_params(link, [name for name, _ in ask.values()], timeout_s)
        for field, (name, scale) in ask.items():
            if name in got and math.isfinite(got[name]):
                values[field] = got[name] * scale
                names[field] = name
    loiter = values.get("loiter_radius_m")
    sysid = values.get("sysid")
    return AutopilotLimits(
        flavour=flavour,
        takeoff_alt_m=values.get("takeoff_alt_m"),
        airspeed_min_mps=values.get("airspeed_min_mps"),
        airspeed_max_mps=values.get("airspeed_max_mps"),
        roll_limit_deg=values.get("roll_limit_deg"),
        loiter_radius_m=abs(loiter) if loiter is not None else None,
        sysid=int(round(sysid)) if sysid is not None else None,
        names=names,
    )


def turn_rate_limit_rad_s(roll_limit_deg: float, speed_mps: float) -> float:
    """Turn rate of a coordinated level turn at bank ``roll_limit_deg`` and ``speed_mps``:
    ``omega = g tan(phi) / V`` (rad/s)."""
    return GRAVITY_MPS2 * math.tan(math.radians(roll_limit_deg)) / speed_mps


def check_limits(limits: AutopilotLimits, uav: Uav) -> list[str]:
    """Check a mission vehicle against its autopilot (see the module docstring).

    Returns
    -------
    list of str
        Warnings (safe), one sentence each, naming both values.

    Raises
    ------
    LimitsError
        With every hard error (joined by "; "), each naming the mission's value and the
        autopilot's parameter and value, e.g. ``mission uav1 speed_max_mps 30 > autopilot
        AIRSPEED_MAX 25``.
    """
    errors: list[str] = []
    warnings: list[str] = []
    me = f"mission {uav.id}"

    def name(field: str) -> str:  # the parameter read, or the flavour's newest name
        return limits.names.get(field) or LIMIT_PARAMS[limits.flavour][field][0][0]

    def missing(field: str, what: str) -> None:
        asked = " or ".join(n for n, _ in LIMIT_PARAMS[limits.flavour][field])
        warnings.append(f"autopilot did not report {asked}: {me} {what} not checked")

    if limits.airspeed_max_mps is None:
        missing("airspeed_max_mps", "speed_max_mps")
    elif uav.speed_max_mps > limits.airspeed_max_mps + 1e-6:
        errors.append(f"{me} speed_max_mps {uav.speed_max_mps:g} > autopilot "
                      f"{name('airspeed_max_mps')} {limits.airspeed_max_mps:g}")
    if limits.airspeed_min_mps is None:
        missing("airspeed_min_mps", "speed_min_mps")
    elif uav.speed_min_mps < limits.airspeed_min_mps - 1e-6:
        errors.append(f"{me} speed_min_mps {uav.speed_min_mps:g} < autopilot "
                      f"{name('airspeed_min_mps')} {limits.airspeed_min_mps:g}")
    omega_max = math.inf
    if limits.roll_limit_deg is None:
        missing("roll_limit_deg", "turn_rate_max_deg_s")
    else:
        omega_max = turn_rate_limit_rad_s(limits.roll_limit_deg, uav.speed_max_mps)
        if math.radians(uav.turn_rate_max_deg_s) > omega_max * (1.0 + 1e-6):
            errors.append(
                f"{me} turn_rate_max_deg_s {uav.turn_rate_max_deg_s:g} > "
                f"{math.degrees(omega_max):.2f} deg/s, what autopilot {name('roll_limit_deg')} "
                f"{limits.roll_limit_deg:g} deg allows at speed_max_mps {uav.speed_max_mps:g} "
                f"(g tan(phi) / V)")
    if limits.takeoff_alt_m is not None and limits.takeoff_alt_m > uav.altitude_m:
        warnings.append(f"autopilot {name('takeoff_alt_m')} {limits.takeoff_alt_m:g} m > "
                        f"{me} altitude_m {uav.altitude_m:g}: the take-off climbs above the "
                        f"mission altitude, then descends to it")
    turn_radius_m = uav.speed_max_mps / math.radians(uav.turn_rate_max_deg_s)
    if limits.loiter_radius_m is not None and 0.0 < limits.loiter_radius_m < turn_radius_m:
        warnings.append(f"autopilot {name('loiter_radius_m')} {limits.loiter_radius_m:g} m < "
                        f"{me} turn radius at speed_max_mps ({turn_radius_m:.0f} m): its LOITER "
                        f"circles wider than that")
    if errors:
        raise LimitsError("; ".join(errors))
    return warnings

