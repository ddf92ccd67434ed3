"""Drying conditions → kinetics (docs/design.md, section "Drying conditions", eqs. D1–D9).

The paper calibrates its kinetics at one condition (20 °C, 43 % RH). To design drying we need
how the surface rate ``β`` and the diffusion coefficient ``D`` change with temperature ``T``,
relative humidity ``RH``, air flow and sample radius. Physics-notes §4 gives the isothermal
evaporation flux of saturated NaCl brine; the mapping from that flux to ``(β, D)`` is an
*assumption with a calibration factor* (:class:`DryingMap`), not a law of the paper.

All functions are pure ``jnp`` and differentiable; temperatures in °C, RH as a fraction.
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np

from .._errors import UserError
from .._jax import jax, jnp

M_W = 0.018015  # kg/mol, molar mass of water
R_GAS = 8.314462618  # J/(mol K)
KELVIN = 273.15

D_LAWS = ("vapour", "vapour_pressure", "drive", "fixed")


def p_sat_pa(T_C) -> jax.Array:
    """Saturation vapour pressure of water over liquid water, Buck (1996), in Pa (eq. D1).

    ``p_sat = 611.21 exp[(18.678 − T/234.5) T/(257.14 + T)]``, T in °C; 2338 Pa at 20 °C.

    Examples:
        >>> round(float(p_sat_pa(20.0)))
        2338
    """
    T = jnp.asarray(T_C, dtype=float)
    return 611.21 * jnp.exp((18.678 - T / 234.5) * T / (257.14 + T))


def water_activity_nacl(T_C) -> jax.Array:
    """Water activity of saturated NaCl brine (its deliquescence RH), CRC/Wexler (eq. D2).

    ``a_w = 0.6920 exp(25/T[K])``, fitted on 10–40 °C: 0.756, 0.754, 0.750 at 10, 20, 40 °C.

    Examples:
        >>> round(float(water_activity_nacl(20.0)), 3)
        0.754
    """
    return 0.6920 * jnp.exp(25.0 / (jnp.asarray(T_C, dtype=float) + KELVIN))


def vapour_diffusivity(T_C) -> jax.Array:
    """Diffusivity of water vapour in air ``D_v = 2.178e-5 (T/273.15 K)^1.81`` m²/s (eq. D3)."""
    return 2.178e-5 * ((jnp.asarray(T_C, dtype=float) + KELVIN) / KELVIN) ** 1.81


def evaporation_flux(T_C, RH, flow=1.0, delta_mm: float = 1.0) -> jax.Array:
    """Isothermal evaporation flux of saturated brine, kg/(m² s) (eq. D4).

    ``J = h_m M_w p_sat(T) (a_w(T) − RH)/(R_gas T)`` with ``h_m = flow · D_v(T)/δ``: vapour
    diffusion across a boundary layer of thickness ``δ/flow`` (the flow factor stands for air
    speed: ``flow = 2`` halves the layer). Negative where ``RH > a_w`` (no drying; the design
    refuses those conditions, see :func:`check_drying`). Only ratios of ``J`` enter the
    kinetics (eq. D5), so ``δ`` cancels.
    """
    T_C = jnp.asarray(T_C, dtype=float)
    h_m = flow * vapour_diffusivity(T_C) / (delta_mm * 1e-3)
    return h_m * M_W * p_sat_pa(T_C) * (water_activity_nacl(T_C) - RH) / (R_GAS * (T_C + KELVIN))


def drive_ratio(T_C, RH, flow=1.0, *, T_ref=20.0, RH_ref=0.43, flow_ref=1.0) -> jax.Array:
    """Evaporation drive relative to the reference conditions, ``J(T, RH, flow)/J_ref`` (eq. D5).

    At fixed RH = 0.43 it is 0.51, 1.85 and 3.29 at 10, 30 and 40 °C (physics-notes §4).

    Examples:
        >>> [round(float(drive_ratio(T, 0.43)), 2) for T in (10.0, 30.0, 40.0)]
        [0.51, 1.85, 3.29]
    """
    return evaporation_flux(T_C, RH, flow) / evaporation_flux(T_ref, RH_ref, flow_ref)


def vapour_transport_ratio(T_C, *, T_ref=20.0) -> jax.Array:
    """Vapour transport through drained pores relative to ``T_ref`` (eq. D8).

    A water-vapour flux driven by a gradient of the saturation ``∇(p_v/p_sat)`` carries
    ``D_v(T) M_w p_sat(T)/(R_gas T) · ∇(p_v/p_sat)`` (eqs. D1, D3; ideal gas), so the
    effective diffusion coefficient of the pore water scales as ``D_v(T) p_sat(T)/T``:

        ``f(T) = [D_v(T) p_sat(T)/T] / [D_v(T_ref) p_sat(T_ref)/T_ref]`` (T in K).

    Examples:
        >>> [round(float(vapour_transport_ratio(T)), 2) for T in (30.0, 40.0)]
        [1.87, 3.33]
    """
    T = jnp.asarray(T_C, dtype=float)

    def g(t):
        return vapour_diffusivity(t) * p_sat_pa(t) / (t + KELVIN)

    return g(T) / g(jnp.asarray(T_ref, dtype=float))


def _concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def check_drying(T_C, RH, flow=1.0) -> None:
    """Refuse conditions under which the brine does not dry (concrete values only).

    Raises:
        UserError: for ``RH ≥ a_w(T)`` (no evaporation at all), RH outside [0, 1), a
            temperature outside the 0–60 °C range of the fits, or ``flow ≤ 0``.
    """
    if not (_concrete(T_C) and _concrete(RH) and _concrete(flow)):
        return
    for T, h, f in np.broadcast(
        np.asarray(T_C, float), np.asarray(RH, float), np.asarray(flow, float)
    ):
        if not (math.isfinite(T) and 0.0 <= T <= 60.0):
            raise UserError(f"temperature {T:g} °C is outside the 0-60 °C range of the fits")
        if not (math.isfinite(h) and 0.0 <= h < 1.0):
            raise UserError(f"RH must be a fraction in [0, 1), got {h:g}")
        if not (math.isfinite(f) and f > 0.0):
            raise UserError(f"flow factor must be > 0, got {f:g}")
        with jax.ensure_compile_time_eval():  # concrete inputs, also inside a jit trace
            a_w = float(water_activity_nacl(T))
        if h >= a_w:
            raise UserError(
                f"RH {h:.2f} ≥ water activity of saturated NaCl brine a_w({T:g} °C)={a_w:.3f}: "
                "the brine does not dry"
            )


class DryingMap(eqx.Module):
    """How drying conditions change the kinetics, relative to reference conditions (eqs. D6–D7).

    The surface rate follows the evaporation drive (eq. D6)

        ``β(T, RH, flow) = β_ref · [J(T, RH, flow)/J(T_ref, RH_ref, 1)]^γ``,

    and the diffusion coefficient of the crystallization index (eq. D7, ``d_law``)

    - ``"vapour"`` (default): ``D = D_ref · D_v(T)/D_v(T_ref)``. Inside the sample water leaves
      by vapour diffusion through the drained pores, which RH and air flow outside do not
      change; only temperature does, through ``D_v``.
    - ``"vapour_pressure"``: ``D = D_ref · [D_v(T) p_sat(T)/T] / [D_v(T_ref) p_sat(T_ref)/T_ref]``
      (eq. D8, :func:`vapour_transport_ratio`): the vapour *flux* through the pores for a
      given gradient of saturation, ×1.87 at 30 °C and ×3.33 at 40 °C relative to 20 °C.
    - ``"drive"``: ``D = D_ref · (J/J_ref)^γ``: everything speeds up together (``b = βR²/D``
      fixed), i.e. drying conditions only rescale time.
    - ``"fixed"``: ``D = D_ref``.

    The exponent ``γ`` (``sensitivity``) is the calibration factor: 1 is the isothermal flux;
    evaporative cooling lowers the surface temperature and can cut the drive by up to ~0.4×
    at the fastest conditions (physics-notes §4), which ``γ < 1`` mimics. Data at a second
    drying condition would fix it; until then the design's answers inherit this assumption.
    The sample radius changes the geometry only (``s = D t/R²``).

    Attributes:
        T_ref: reference temperature (°C) of the calibration data.
        RH_ref: reference relative humidity (fraction).
        flow_ref: reference flow factor (1 = the calibration's air flow).
        sensitivity: exponent γ > 0 on the drive ratio.
        d_law: ``"vapour"`` | ``"vapour_pressure"`` | ``"drive"`` | ``"fixed"``.
    """

    T_ref: float = 20.0
    RH_ref: float = 0.43
    flow_ref: float = 1.0
    sensitivity: float = 1.0
    d_law: str = eqx.field(static=True, default="vapour")

    def __check_init__(self):
        if self.d_law not in D_LAWS:
            raise UserError(f"d_law must be one of {', '.join(D_LAWS)}, got {self.d_law!r}")
        if _concrete(self.sensitivity) and not float(self.sensitivity) > 0:
            raise UserError(f"drying sensitivity must be > 0, got {self.sensitivity}")
        check_drying(self.T_ref, self.RH_ref, self.flow_ref)

    def rate_factor(self, T_C, RH, flow=1.0) -> jax.Array:
        """Factor on the surface rate β (eq. D6)."""
        ratio = drive_ratio(
            T_C, RH, flow, T_ref=self.T_ref, RH_ref=self.RH_ref, flow_ref=self.flow_ref
        )
        # Below a_w the ratio is > 0; the floor only keeps traced values finite elsewhere.
        return jnp.maximum(ratio, 1e-12) ** self.sensitivity

    def diffusion_factor(self, T_C, RH, flow=1.0) -> jax.Array:
        """Factor on the diffusion coefficient D (eq. D7)."""
        if self.d_law == "vapour":
            return vapour_diffusivity(T_C) / vapour_diffusivity(self.T_ref)
        if self.d_law == "vapour_pressure":
            return vapour_transport_ratio(T_C, T_ref=self.T_ref)
        if self.d_law == "drive":
            return self.rate_factor(T_C, RH, flow)
        return jnp.ones_like(jnp.asarray(T_C, dtype=float))

    def kinetics(self, params, T_C, RH, flow=1.0, R=None):
        """Parameters at the conditions ``(T, RH, flow, R)`` from reference ones (eqs. D6–D7).

        ``β`` scales by :meth:`rate_factor` (so ``t_T`` by its inverse: ``i_T`` is a bond
        property and keeps its value), ``D`` by :meth:`diffusion_factor`; ``R`` (mm) replaces
        ``params.R`` when given. Concrete conditions are checked (:func:`check_drying`).

        Examples:
            >>> from cembond_jax import Params
            >>> p = DryingMap().kinetics(Params(0.9, 17.0, 9.0, 7.0), 30.0, 0.43)
            >>> round(float(p.t_T), 3)
            4.856
        """
        from .._params import Params

        check_drying(T_C, RH, flow)
        f_beta = self.rate_factor(T_C, RH, flow)
        f_D = self.diffusion_factor(T_C, RH, flow)
        return Params(
            i_T=params.i_T,
            D=params.D * f_D,
            t_T=None if params.t_T is None else params.t_T / f_beta,
            k=params.k,
            R=params.R if R is None else R,
        )

    def transfer_coefficient(self, h, T_C, RH, flow=1.0) -> jax.Array:
        """The flux law's mass-transfer coefficient at the conditions ``(T, RH, flow)``
        from its reference value ``h`` (mm/h) (eq. D9).

        ``h = h_ref · (J/J_ref)^γ``: it follows the evaporation drive as ``β`` does (eq.
        D6, :meth:`rate_factor`); with :meth:`kinetics` (``D`` by
        :meth:`diffusion_factor`; ``t_T = None`` stays ``None``) it gives the flux law's
        kinetics at the conditions, ``Bi = hR/D`` (eq. K9).

        Examples:
            >>> round(float(DryingMap().transfer_coefficient(2.0, 30.0, 0.43)), 3)
            3.706
        """
        check_drying(T_C, RH, flow)
        return h * self.rate_factor(T_C, RH, flow)
