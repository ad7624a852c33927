"""Planar vehicle model (23): a point-mass reduction of a small survey AUV.

The paper writes the agent dynamics as ``M(x) x'' + h(x, x') + g(x) = u`` (23).
adjointdoc uses the horizontal-plane, heading-slaved reduction of a REMUS-100-class
AUV (see ``docs/agents.md`` for the sources and why the reduction is adequate at a
10 s sensor step)::

    (m + m_a) dv/dt + (d1 + d2 |v|) v = u,     |u| <= F_max,
    dx/dt = v + w(x, t),

where ``v`` is the velocity through the water, ``w`` the ocean drift, ``g = 0``
(neutrally buoyant at constant depth) and ``h = (d1 + d2 |v|) v`` the drag.
The thrust bound ``F_max = d1 u_max + d2 u_max^2`` makes the terminal speed
through water exactly ``u_max``.

Units: the parameters are given in SI (kg, kg/s, kg/m) as they are published;
:meth:`VehicleParams.rates` converts them to the km / hour units of adjointdoc.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

from adjointdoc.errors import ValidationError

__all__ = ["VehicleParams", "step_velocity", "terminal_speed"]

#: metres per km and seconds per hour, for the SI -> km/h conversion
_M_PER_KM = 1000.0
_S_PER_H = 3600.0


@dataclass(frozen=True)
class VehicleParams:
    """Point-mass AUV parameters (frozen, validated on construction).

    Parameters
    ----------
    mass_kg : float
        Dry mass of the vehicle, kg. Default 30.5 kg (REMUS-100, Prestero 2001).
    added_mass_kg : float
        Surge added mass ``-X_udot``, kg. Default 0.93 kg (Prestero 2001).
    linear_drag_kg_s : float
        Linear drag coefficient ``d1``, kg/s. Default 2.0 kg/s (an approximate
        low-speed skin-friction term; REMUS models are quadratic-dominated).
    quadratic_drag_kg_m : float
        Quadratic drag coefficient ``d2 = -X_u|u|``, kg/m. Default 1.62 kg/m
        (Prestero 2001).
    u_max_kmh : float
        Terminal speed through water at full thrust, km/h. Default 5.4 km/h
        (1.5 m/s, REMUS-100 cruise speed).

    Notes
    -----
    All coefficients must be non-negative, the total mass and ``u_max`` positive,
    and at least one drag coefficient positive (otherwise the speed would not
    saturate).
    """

    mass_kg: float = 30.5
    added_mass_kg: float = 0.93
    linear_drag_kg_s: float = 2.0
    quadratic_drag_kg_m: float = 1.62
    u_max_kmh: float = 5.4

    def __post_init__(self) -> None:
        for name in ("mass_kg", "u_max_kmh"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise ValidationError(
                    f"VehicleParams {name}={val!r} must be positive and finite "
                    f"(allowed: 0 < {name} < inf); e.g. {name}={getattr(VehicleParams, name)}"
                )
        for name in ("added_mass_kg", "linear_drag_kg_s", "quadratic_drag_kg_m"):
            val = getattr(self, name)
            if not np.isfinite(val) or val < 0:
                raise ValidationError(
                    f"VehicleParams {name}={val!r} must be non-negative and finite "
                    f"(allowed: 0 <= {name} < inf)"
                )
        if self.linear_drag_kg_s == 0 and self.quadratic_drag_kg_m == 0:
            raise ValidationError(
                "VehicleParams linear_drag_kg_s=0 and quadratic_drag_kg_m=0: without drag the "
                "speed never saturates at u_max; give at least one positive drag coefficient"
            )

    @classmethod
    def for_scenario(cls, scenario, **overrides) -> VehicleParams:
        """The vehicle of a scenario: its top speed is the scenario's ``u_max_kmh``.

        The scenario is the single source of the speed bound, for the density
        (the speed disk of the control) and for the agents (the terminal speed
        through water at full thrust); the drift adds to it.
        """
        return cls(**{"u_max_kmh": float(scenario.u_max_kmh), **overrides})

    def check_speed(self, top_kmh: float, what: str = "the control") -> None:
        """Refuse a commanded speed above this vehicle's top speed ``u_max_kmh``.

        Parameters
        ----------
        top_kmh : float
            The largest speed through the water asked for, km/h (e.g. ``max |u|``
            of a control).
        what : str
            What asks for it, for the message.

        Raises
        ------
        ValidationError
            Naming the speed, the vehicle's top speed and where it came from: the
            default vehicle is a REMUS-100 at its cruise speed (5.4 km/h), slower
            than the scenario's speed bound (``Scenario.u_max_kmh``, 6.5 km/h by
            default), so a control optimised for a scenario needs the vehicle of
            that scenario, :meth:`for_scenario`.
        """
        if top_kmh <= self.u_max_kmh * (1 + 1e-9):
            return
        default = self.u_max_kmh == type(self).u_max_kmh
        origin = (" (the default VehicleParams: a REMUS-100 at its 1.5 m/s cruise speed, not "
                  "a scenario's speed bound)" if default else "")
        raise ValidationError(
            f"{what} asks for {top_kmh:.6g} km/h, above the vehicle's top speed "
            f"{self.u_max_kmh:.6g} km/h{origin}; one vehicle has one speed: build the vehicle "
            f"of the scenario the control was optimised for, VehicleParams.for_scenario("
            f"scenario) (its u_max_kmh, 6.5 km/h in the paper's scenario), or "
            f"VehicleParams(u_max_kmh={top_kmh:.6g}) or faster"
        )

    @property
    def total_mass_kg(self) -> float:
        """Mass plus added mass, kg (the isotropic M of (23) in this reduction)."""
        return self.mass_kg + self.added_mass_kg

    @property
    def max_thrust_n(self) -> float:
        """Thrust bound ``F_max = d1 u_max + d2 u_max^2``, N (SI)."""
        u = self.u_max_kmh * _M_PER_KM / _S_PER_H
        return self.linear_drag_kg_s * u + self.quadratic_drag_kg_m * u * u

    def rates(self) -> tuple[float, float, float]:
        """Per-unit-mass coefficients in km/h units.

        Returns
        -------
        a1 : float
            ``d1 / M`` in 1/h.
        a2 : float
            ``d2 / M`` in 1/km.
        f_max : float
            ``F_max / M`` in km/h^2, equal to ``a1 u_max + a2 u_max^2`` exactly.
        """
        M = self.total_mass_kg
        a1 = self.linear_drag_kg_s / M * _S_PER_H
        a2 = self.quadratic_drag_kg_m / M * _M_PER_KM
        u = self.u_max_kmh
        # f_max is formed in km/h units from a1, a2 so that the terminal speed is
        # u_max to round-off, not merely up to an SI round trip.
        return a1, a2, a1 * u + a2 * u * u

    def to_dict(self) -> dict:
        """Plain-data description, for dataset attributes."""
        return asdict(self)

    def to_json(self) -> str:
        """JSON string of :meth:`to_dict` (netCDF rejects dict attributes)."""
        return json.dumps(self.to_dict(), sort_keys=True)


def terminal_speed(params: VehicleParams, thrust_fraction: float = 1.0) -> float:
    """Steady speed through water under a constant thrust ``thrust_fraction * F_max``.

    Parameters
    ----------
    params : VehicleParams
    thrust_fraction : float
        In [0, 1].

    Returns
    -------
    float
        Speed, km/h; equals ``u_max`` for ``thrust_fraction = 1``.

    Notes
    -----
    Positive root of ``a2 s^2 + a1 s = f``, written as
    ``s = 2 f / (a1 + sqrt(a1^2 + 4 a2 f))`` to avoid cancellation when a2 -> 0.
    """
    if not 0.0 <= thrust_fraction <= 1.0:
        raise ValidationError(
            f"thrust_fraction={thrust_fraction!r} must lie in [0, 1] (a fraction of F_max)"
        )
    a1, a2, f_max = params.rates()
    f = thrust_fraction * f_max
    if f == 0.0:
        return 0.0
    return 2.0 * f / (a1 + np.sqrt(a1 * a1 + 4.0 * a2 * f))


def step_velocity(
    v: np.ndarray, force: np.ndarray, dt_hours: float, params: VehicleParams
) -> np.ndarray:
    """One backward-Euler step of the water-relative velocity (NumPy reference).

    Parameters
    ----------
    v : ndarray, shape (..., 2)
        Velocity through water, km/h.
    force : ndarray, shape (..., 2)
        Thrust per unit mass, km/h^2; its norm is clipped to ``F_max / M``.
    dt_hours : float
        Step, hours.
    params : VehicleParams

    Returns
    -------
    ndarray, shape (..., 2)
        The new velocity, km/h, with ``|v| <= u_max``.

    Notes
    -----
    Backward Euler on ``v' = f - (a1 + a2 |v|) v`` gives
    ``v1 (1 + dt a1 + dt a2 |v1|) = b`` with ``b = v0 + dt f``, so ``v1`` is
    parallel to ``b`` and its norm ``s`` solves ``dt a2 s^2 + (1 + dt a1) s = |b|``:

        s = 2 |b| / ((1 + dt a1) + sqrt((1 + dt a1)^2 + 4 dt a2 |b|)).

    The scheme is unconditionally stable and monotone in ``|b|``. With
    ``|v0| <= u_max`` and ``|f| <= f_max = a1 u_max + a2 u_max^2`` we get
    ``|b| <= u_max (1 + dt a1 + dt a2 u_max)``, whose root is exactly ``u_max``,
    so the speed bound holds by construction; a final clip removes round-off.
    The compiled kernel in :mod:`adjointdoc._kernels.agents` applies the same formula.
    """
    a1, a2, f_max = params.rates()
    v = np.asarray(v, dtype=float)
    f = np.asarray(force, dtype=float)
    fn = np.linalg.norm(f, axis=-1, keepdims=True)
    f = np.where(fn > f_max, f * (f_max / np.maximum(fn, 1e-300)), f)
    b = v + dt_hours * f
    bn = np.linalg.norm(b, axis=-1, keepdims=True)
    c = 1.0 + dt_hours * a1
    s = 2.0 * bn / (c + np.sqrt(c * c + 4.0 * dt_hours * a2 * bn))
    s = np.minimum(s, params.u_max_kmh)
    out = np.where(bn > 0, b * (s / np.maximum(bn, 1e-300)), 0.0)
    # scaling by s / |b| can round |v| one ulp above u_max
    over = np.linalg.norm(out, axis=-1, keepdims=True) > params.u_max_kmh
    while np.any(over):
        out = np.where(over, out * (1.0 - 1e-15), out)
        over = np.linalg.norm(out, axis=-1, keepdims=True) > params.u_max_kmh
    return out
