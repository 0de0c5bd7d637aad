"""Fixed-wing vehicle model of the bundled SITL: the paper's unicycle with limits.

Contract
--------
State (ENU metres from mission home, ENU math heading):
``east_m, north_m, up_m, heading_rad`` (0 = east, counter-clockwise positive),
``speed_mps`` (airspeed), ``turn_rate_rad_s``.
Kinematics (the paper's eq. (8) with a speed state)::

    east'    = V cos(psi) + wind_east
    north'   = V sin(psi) + wind_north
    psi'     = omega,            |omega| <= turn_rate_max_rad_s
    V'       = a,                |a| <= accel_max_mps2,  V in [V_min, V_max] when flying
    up'      = climb,            |climb| <= climb_rate_max_mps

Integration is exact for a step with constant turn rate and constant acceleration (the
closed-form arc integral), on a fixed step ``dt_s`` chosen by the caller (50 Hz in the
SITL), so a run is identical whatever the wall-clock speed-up.  Wind is a constant vector
added to the ground velocity; noise (seeded, :class:`Noise`) only perturbs what the
autopilot *reports*, never the true state, so runs stay reproducible.
"""

from __future__ import annotations

__all__ = [
    "VehicleParams",
    "VehicleState",
    "Noise",
    "step_vehicle",
    "ground_velocity",
    "bank_limit_deg",
    "G_MPS2",
]

import cmath
import math
import random
from dataclasses import dataclass, replace

#: standard gravity (m/s^2): coordinated turn, tan(bank) = V * turn rate / g
G_MPS2 = 9.80665

@dataclass(frozen=True)
class VehicleParams:
    """Limits of one simulated fixed-wing.

    Parameters
    ----------
    speed_min_mps, speed_max_mps : float
        Airspeed envelope while flying.
    turn_rate_max_rad_s : float
        Largest |psi'| the airframe can hold (bank-limited coordinated turn).
    accel_max_mps2 : float
        Largest |V'|.
    climb_rate_max_mps : float
        Largest |up'|.
    altitude_m : float
        Cruise altitude above home (the paper: constant, one per vehicle).
    wind_east_mps, wind_north_mps : float
        Constant wind, added to the ground velocity.
    roll_time_constant_s : float
        First-order time constant of the bank angle following its demand in the ArduPilot
        flavour's GUIDED (ArduPlane's roll loop: its ``RLL2SRV_TCONST``, 0.5 s by default);
        0 turns the roll model off
        (the turn-rate command is flown at once, as the PX4 flavour does).
    speed_time_constant_s : float
        First-order time constant of the airspeed following a GUIDED_CHANGE_SPEED in the
        ArduPilot flavour (ArduPlane's TECS, a few seconds); 0 = the acceleration limit only.
    """

    speed_min_mps: float = 18.0
    speed_max_mps: float = 28.0
    turn_rate_max_rad_s: float = math.radians(10.0)
    accel_max_mps2: float = 2.0
    climb_rate_max_mps: float = 5.0
    altitude_m: float = 100.0
    wind_east_mps: float = 0.0
    wind_north_mps: float = 0.0
    roll_time_constant_s: float = 0.5
    speed_time_constant_s: float = 4.0

    @property
    def speed_cruise_mps(self) -> float:
        """Middle of the envelope, the default cruise airspeed."""
        return 0.5 * (self.speed_min_mps + self.speed_max_mps)


@dataclass(frozen=True)
class VehicleState:
    """True state of one vehicle (ENU, metres, radians, seconds)."""

    east_m: float = 0.0
    north_m: float = 0.0
    up_m: float = 0.0
    heading_rad: float = 0.0
    speed_mps: float = 0.0
    turn_rate_rad_s: float = 0.0
    climb_mps: float = 0.0


@dataclass
class Noise:
    """Seeded measurement noise on reported position and heading (standard deviations)."""

    position_std_m: float = 0.0
    heading_std_rad: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    def perturb(self, state: VehicleState) -> VehicleState:
        """Return ``state`` as a noisy sensor would report it."""
        if self.position_std_m <= 0.0 and self.heading_std_rad <= 0.0:
            return state
        g = self._rng.gauss
        return replace(
            state,
            east_m=state.east_m + g(0.0, self.position_std_m),
            north_m=state.north_m + g(0.0, self.position_std_m),
            heading_rad=state.heading_rad + g(0.0, self.heading_std_rad),
        )


def bank_limit_deg(params: VehicleParams) -> float:
    """Bank angle (deg) that flies the turn-rate limit at the top speed: tan(phi) =
    V_max omega_max / g. The vehicle turns at ``turn_rate_max_rad_s`` at every speed of its
    envelope (the unicycle's limit), so its roll limit must allow that turn at ``V_max``
    (an autopilot reporting less could not fly the vehicle's own turns)."""
    return math.degrees(math.atan(params.speed_max_mps * params.turn_rate_max_rad_s / G_MPS2))


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _arc_weights(z: complex) -> tuple[complex, complex]:
    """phi1(z) = (e^z - 1)/z and psi(z) = int_0^1 s e^(z s) ds, without cancellation.

    Small |z| (every realistic step: |w h| <= 0.01) uses the Taylor series
    phi1 = sum z^k/(k+1)!, psi = sum z^k/(k! (k+2)); larger |z| the closed forms.
    """
    if abs(z) < 0.1:
        phi1 = psi = 0j
        term = 1.0 + 0j  # z^k / k!
        for k in range(10):
            phi1 += term / (k + 1)
            psi += term / (k + 2)
            term *= z / (k + 1)
        return phi1, psi
    ez = cmath.exp(z)
    return (ez - 1.0) / z, (ez * (z - 1.0) + 1.0) / (z * z)


def ground_velocity(state: VehicleState, params: VehicleParams) -> tuple[float, float]:
    """Ground velocity (east, north) in m/s: airspeed along the heading plus wind."""
    return (
        state.speed_mps * math.cos(state.heading_rad) + params.wind_east_mps,
        state.speed_mps * math.sin(state.heading_rad) + params.wind_north_mps,
    )


def step_vehicle(
    state: VehicleState,
    params: VehicleParams,
    speed_cmd_mps: float,
    turn_rate_cmd_rad_s: float,
    up_cmd_m: float,
    dt_s: float,
    *,
    flying: bool = True,
) -> VehicleState:
    """Advance one fixed step under saturated commands.

    Parameters
    ----------
    state : VehicleState
        State at the start of the step.
    params : VehicleParams
        Limits.
    speed_cmd_mps, turn_rate_cmd_rad_s, up_cmd_m : float
        Commanded airspeed, turn rate and altitude; clipped to the envelope here.
    dt_s : float
        Step (s).
    flying : bool
        On the ground (take-off roll) the speed may be below ``speed_min_mps`` and the
        vehicle does not turn.

    Returns
    -------
    VehicleState
        State at the end of the step; the position is the exact integral of a constant-
        acceleration, constant-turn-rate arc.
    """
    v_lo = params.speed_min_mps if flying else 0.0
    v_cmd = _clip(speed_cmd_mps, v_lo, params.speed_max_mps)
    a = _clip((v_cmd - state.speed_mps) / dt_s, -params.accel_max_mps2, params.accel_max_mps2)
    w_max = params.turn_rate_max_rad_s
    w = _clip(turn_rate_cmd_rad_s, -w_max, w_max) if flying else 0.0
    v0 = state.speed_mps
    psi0 = state.heading_rad
    h = dt_s
    # integral over [0, h] of (v0 + a t) exp(i (psi0 + w t)) dt
    #   = exp(i psi0) (v0 h phi1(z) + a h^2 psi(z)),  z = i w h
    phi1, psi = _arc_weights(1j * w * h)
    disp = cmath.exp(1j * psi0) * (v0 * h * phi1 + a * h * h * psi)
    climb = _clip(
        (up_cmd_m - state.up_m) / h, -params.climb_rate_max_mps, params.climb_rate_max_mps
    )
    if not flying:
        climb = 0.0
    heading = math.remainder(psi0 + w * h, math.tau)
    wind_e, wind_n = (params.wind_east_mps, params.wind_north_mps) if flying else (0.0, 0.0)
    return VehicleState(
        east_m=state.east_m + disp.real + wind_e * h,
        north_m=state.north_m + disp.imag + wind_n * h,
        up_m=max(0.0, state.up_m + climb * h),
        heading_rad=heading,
        speed_mps=v0 + a * h,
        turn_rate_rad_s=w,
        climb_mps=climb,
    )
