"""Autopilot guidance laws of the bundled SITL (the paper's sub-problem 5).

Trajectory tracking
-------------------
The reference is a virtual unicycle ``(x_r, y_r, psi_r, v_r, omega_r)`` streamed by the
companion (the TG of eq. (8)).  The error is expressed in the vehicle's body frame
(Kanayama, Kimura, Miyazaki, Noguchi, "A stable tracking control method for an autonomous
mobile robot", ICRA 1990)::

    x_e =  cos(psi) (x_r - x) + sin(psi) (y_r - y)      (along track, + = reference ahead)
    y_e = -sin(psi) (x_r - x) + cos(psi) (y_r - y)      (cross track, + = reference left)
    th_e = wrap(psi_r - psi)

    x_e' =  omega y_e - v + v_r cos(th_e)
    y_e' = -omega x_e + v_r sin(th_e)
    th_e' = omega_r - omega

Law (Kanayama's structure, with the position errors normalised by
``s = sqrt(1 + (x_e^2 + y_e^2)/L^2)`` and the heading error taken at half angle, as in the
saturated global tracking controller of Lee, Cho, Hwang, Park & Choi, "Tracking control of
unicycle-modeled mobile robots using a saturation feedback controller", IEEE TCST 2001)::

    v     = v_r cos(th_e) + k_x x_e / s
    omega = omega_r + k_y v_r y_e cos(th_e/2) / s + k_th sin(th_e/2)

With ``W = k_y L^2 (s - 1) + 4 (1 - cos(th_e/2))`` (positive definite on
``th_e in (-pi, pi]``, radially unbounded in the position error)::

    W' = -k_x k_y x_e^2 / s^2 - 2 k_th sin^2(th_e/2)  <= 0

and by LaSalle's principle (``v_r > 0``) the only invariant set in ``W' = 0`` is the origin
(``sin(th_e/2) = 0`` only at ``th_e = 0``, unlike Kanayama's ``sin(th_e)``, which also vanishes
when the vehicle flies exactly away from the reference), so the tracking error converges from
any initial error: global asymptotic stability.  Why this law: it uses exactly what the TG
provides (position, heading, speed and feed-forward turn rate), it reduces to the classic
linear Kanayama law near the reference, and the normalisation bounds the feedback terms
(``|v - v_r cos th_e| <= k_x L``, ``|omega - omega_r| <= k_y v_r L + k_th``) so the gains can be
sized against the margins the TG leaves below the airframe's limits.  The commanded speed
and turn rate are finally clipped to ``[V_min, V_max]`` and ``|omega| <= omega_max``
(saturation; a fixed wing cannot fly below ``V_min > 0``); the Lyapunov argument is exact
only while the clip is inactive, so convergence from large errors (kilometres, heading
errors up to 180 deg) with saturation active is verified by tests instead.  Catching up
is limited by physics: a vehicle 2 km behind closes at ``V_max - v_r`` at best.

Gains come from the airframe (:func:`gains_for`): a lateral natural frequency of half the
turn-rate limit with damping 0.9, ``L`` chosen so that far from the track the vehicle
intercepts it at about 45 degrees, and ``k_x`` so that the along-track correction spans
the speed envelope.

Other modes
-----------
:func:`orbit_control` circles a point (LOITER, RTL, DO_REPOSITION, CIRCLE) with the vector
field of Nelson, Barber, McLain & Beard (IEEE TRO 2007); far from the circle it flies
straight at the centre.  :func:`course_control` holds a course (GUIDED_CHANGE_HEADING).
"""

from __future__ import annotations

__all__ = [
    "Reference",
    "TrackingGains",
    "gains_for",
    "tracking_control",
    "orbit_control",
    "course_control",
]

import math
from dataclasses import dataclass

from sim.vehicle import VehicleParams, VehicleState


@dataclass(frozen=True)
class Reference:
    """A reference point of the trajectory (ENU metres, ENU heading, speed, turn rate)."""

    east_m: float
    north_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_rad_s: float = 0.0

    def propagate(self, dt_s: float) -> Reference:
        """The reference unicycle ``dt_s`` later at constant speed and turn rate."""
        if dt_s == 0.0:
            return self
        v, w, psi = self.speed_mps, self.turn_rate_rad_s, self.heading_rad
        if abs(w * dt_s) > 1e-9:
            de = v / w * (math.sin(psi + w * dt_s) - math.sin(psi))
            dn = -v / w * (math.cos(psi + w * dt_s) - math.cos(psi))
        else:
            de = v * dt_s * math.cos(psi)
            dn = v * dt_s * math.sin(psi)
        return Reference(
            self.east_m + de,
            self.north_m + dn,
            math.remainder(psi + w * dt_s, math.tau),
            v,
            w,
        )


@dataclass(frozen=True)
class TrackingGains:
    """Gains of the tracking law (see module docstring)."""

    k_x_per_s: float
    k_y_per_m2: float
    k_theta_per_s: float
    length_scale_m: float


def gains_for(params: VehicleParams) -> TrackingGains:
    """Gains sized from the airframe limits.

    The linearised cross-track loop ``y_e'' + k_th y_e' + k_y v^2 y_e = 0`` gets natural
    frequency ``w_n = omega_max / 2`` and damping 0.9 at the cruise speed; ``L`` makes the
    far-field intercept angle ``asin(k_y v L / k_th)`` about 45 degrees.
    """
    v = params.speed_cruise_mps
    wn = 0.5 * params.turn_rate_max_rad_s
    k_th = 2.0 * 0.9 * wn
    k_y = wn * wn / (v * v)
    length = 0.7 * k_th / (k_y * v)
    k_x = max(0.05, 0.5 * (params.speed_max_mps - params.speed_min_mps) / length)
    return TrackingGains(k_x, k_y, k_th, length)


def tracking_control(
    state: VehicleState, ref: Reference, gains: TrackingGains
) -> tuple[float, float]:
    """Speed and turn-rate commands (unsaturated) tracking ``ref``.

    Returns
    -------
    (speed_mps, turn_rate_rad_s) : tuple of float
        The caller (the vehicle model) clips them to the airframe's envelope.
    """
    c, s_ = math.cos(state.heading_rad), math.sin(state.heading_rad)
    de = ref.east_m - state.east_m
    dn = ref.north_m - state.north_m
    x_e = c * de + s_ * dn
    y_e = -s_ * de + c * dn
    th_e = math.remainder(ref.heading_rad - state.heading_rad, math.tau)
    L = gains.length_scale_m
    s = math.sqrt(1.0 + (x_e * x_e + y_e * y_e) / (L * L))
    v = ref.speed_mps * math.cos(th_e) + gains.k_x_per_s * x_e / s
    half = 0.5 * th_e
    w = (
        ref.turn_rate_rad_s
        + gains.k_y_per_m2 * ref.speed_mps * y_e * math.cos(half) / s
        + gains.k_theta_per_s * math.sin(half)
    )
    return v, w


def course_control(
    state: VehicleState, course_rad: float, params: VehicleParams, *, gain_per_s: float = 0.0
) -> float:
    """Turn-rate command holding an ENU course (proportional, saturated by the model)."""
    k = gain_per_s or 2.0 * params.turn_rate_max_rad_s
    return k * math.remainder(course_rad - state.heading_rad, math.tau)


def orbit_control(
    state: VehicleState,
    center_east_m: float,
    center_north_m: float,
    radius_m: float,
    params: VehicleParams,
    *,
    clockwise: bool = True,
    k_orbit: float = 2.0,
) -> float:
    """Turn-rate command flying a circle of ``radius_m`` around a centre.

    Vector field: desired course = tangent direction + atan(k (d - R) / R) towards the
    centre, plus the feed-forward turn rate V / R on the circle.
    """
    de = state.east_m - center_east_m
    dn = state.north_m - center_north_m
    d = math.hypot(de, dn)
    phi = math.atan2(dn, de)  # bearing centre -> vehicle
    lam = -1.0 if clockwise else 1.0  # ENU: counter-clockwise = positive turn
    tangent = phi + lam * math.pi / 2.0
    course = tangent + lam * math.atan(k_orbit * (d - radius_m) / max(radius_m, 1.0))
    ff = lam * state.speed_mps / max(radius_m, 1.0) if d < 2.0 * radius_m else 0.0
    return ff + course_control(state, course, params)
