"""The fit's Jacobian, stage by stage: each parameter reruns only the part of the chain it reaches.

The concentrations and the scattering fields reach R and T only through the optical
depths, wavelength by wavelength: tau_a(lambda) = sum_i C_i K_i(lambda) and
tau_s(lambda) = s (lambda / 800 nm)^-e (:mod:`harness.model.biochemistry`).  Before the
instrument, the chain is a function of (tau_a, tau_s) at each wavelength of its grid on
its own, and the instrument (:func:`harness.loop.effects.instrument`) is linear.  So, by
the chain rule,

    dR/dC_i = B[ dR/dtau_a * K_i ],   dR/ds = B[ dR/dtau_s * tau_s / s ],
    dR/de = B[ -dR/dtau_s * tau_s ln(lambda / 800 nm) ],

with B the instrument, and the two partial derivatives at every wavelength come from two
forward differences of the chain in tau_a and in tau_s, whatever the number of fitted
depth fields (eight in the loop's fits).  The coefficient blend's weight w moves both K
and n(lambda) linearly (:func:`harness.loop.effects.blend_derivative`), so
dR/dw = B[ dR/dtau_a * sum_i C_i dK_i/dw ] + a forward difference of the faces alone in n
(none without faces; the whole chain with ``dielectric_faces``, whose index also reads the
table's n at 800 nm).  Every other parameter is a forward difference
of the chain from the first stage it reaches (:func:`harness.loop.effects.rerun_chain`):
the surface's from the faces, the bandpass's from the instrument, g and the effects'
structure parameters from the slab, with scipy's ``2-point`` steps, so those columns are
the ones scipy's own differences give.  The depth and blend columns differ from scipy's by
the differences' truncation (about 1e-4 relative where the slab tables are smooth, up to
1e-2 where a step crosses a cell of their bilinear grid).

References
----------
Nocedal, J. and Wright, S. J. (2006) Numerical Optimization, 2nd ed., Springer,
section 8.1 (finite-difference derivative approximations) and 8.2 (automatic differentiation: the chain rule through
intermediate quantities).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from harness.loop.effects import ChainStages, blend_derivative, detected_on_grid, instrument, rerun_chain
from harness.model.biochemistry import DEPTH_FIELDS, REFERENCE_WAVELENGTH_NM, SCATTERING_FIELDS
from harness.model.prospect_coefficients import CONSTITUENTS

__all__ = ["BLEND_WEIGHT", "DEPTH_REL_STEP", "DEPTH_STEP_FLOOR", "chain_jacobian", "chain_runs"]

#: The coefficient blend's weight: it reaches the chain through tau_a and n(lambda).
BLEND_WEIGHT = "coefficient_blend.prospect5_weight"
#: Relative step of the differences in tau_a and tau_s (unitless).  A bilinear cell of the slab
#: tables spans 0.74% in tau (ln(20 / 0.01) / 1023), so a step of 1e-6 stays inside one cell at
#: almost every wavelength and gives its slope; rounding adds about eps / 1e-6 = 2e-10 relative.
DEPTH_REL_STEP = 1e-6
#: Smallest optical depth a depth step is taken relative to (unitless), so that a wavelength
#: without absorption still gets a finite step.
DEPTH_STEP_FLOOR = 1e-3


def chain_jacobian(stages: ChainStages, x: np.ndarray, names: Sequence[str], scale: np.ndarray,
                   lower: np.ndarray, upper: np.ndarray, unpack: Callable, rel_step: float = 1e-4) -> np.ndarray:
    """Jacobian of the residuals ``[R - r, T - t]`` in the scaled variables ``x``.

    Parameters
    ----------
    stages : ChainStages
        The chain run at ``x`` (:func:`harness.loop.effects.run_chain`).
    x : ndarray, shape (n,)
        Scaled variables (unitless); ``x * scale`` are the parameters.
    names : sequence of str
        Each variable's name: a leaf field, or ``effect.parameter``.
    scale : ndarray, shape (n,)
        The variables' scales, in each parameter's unit.
    lower, upper : ndarray, shape (n,)
        Bounds of ``x``; a step that would cross one is taken backwards, as scipy does.
    unpack : callable
        ``unpack(x) -> (leaf, effect parameters)``.
    rel_step : float
        Relative step of the differences in ``x`` (scipy's ``diff_step``); the depths take
        :data:`DEPTH_REL_STEP`.

    Returns
    -------
    ndarray, shape (2 m, n)
        d residual / d x_j, the R rows above the T rows, for the chain's m wavelengths.
    """
    r0, t0 = detected_on_grid(stages)
    base = stages.simulation
    columns = {}
    blend_chained = BLEND_WEIGHT in names and "dielectric_faces" not in stages.effects
    concentrations = [f for f in CONSTITUENTS if f in names]
    if concentrations or blend_chained:
        dr, dt = _absorption_derivative(stages, r0, t0)
        columns.update({f: (dr * stages.sub.specific[f], dt * stages.sub.specific[f]) for f in concentrations})
        if blend_chained:
            columns[BLEND_WEIGHT] = _blend_column(stages, r0, t0, dr, dt)
    scattering = [f for f in SCATTERING_FIELDS if f in names]
    if scattering:
        columns.update(_scattering_columns(stages, r0, t0, scattering))
    jac = np.empty((2 * base.wavelength_nm.size, len(names)))
    chained = [j for j, name in enumerate(names) if name in columns]
    if chained:  # every chain-rule column through the instrument at once
        seen = instrument(np.stack([c for j in chained for c in columns[names[j]]]), stages)
        for k, j in enumerate(chained):
            jac[:, j] = scale[j] * np.concatenate([seen[2 * k], seen[2 * k + 1]])
    for j, name in enumerate(names):
        if name in columns:
            continue
        moved = x.copy()
        step = _step(x[j], lower[j], upper[j], rel_step)
        moved[j] += step
        dx = moved[j] - x[j]
        leaf, params = unpack(moved)
        if "." in name:
            other = rerun_chain(stages, effect_params=params).simulation
        else:
            other = rerun_chain(stages, leaf=leaf).simulation
        jac[:, j] = np.concatenate([other.reflectance - base.reflectance,
                                    other.transmittance - base.transmittance]) / dx
    return jac


def chain_runs(names: Sequence[str], effects: Sequence[str]) -> int:
    """How many (whole or partial) runs of the chain :func:`chain_jacobian` makes for ``names``
    with ``effects`` on."""
    absorption = any(n in CONSTITUENTS for n in names)
    scattering = any(n in SCATTERING_FIELDS for n in names)
    runs = int(absorption) + int(scattering)
    for name in names:
        if name in DEPTH_FIELDS:
            continue
        if name == BLEND_WEIGHT and "dielectric_faces" not in effects:
            runs += int("surface" in effects or "plate_stack" in effects) + int(not absorption)
        else:
            runs += 1
    return runs


def _step(x: float, lower: float, upper: float, rel_step: float) -> float:
    """scipy's ``2-point`` step for one variable (``_compute_absolute_step`` and
    ``_adjust_scheme_to_bounds``): ``rel_step * |x|`` away from zero, ``sqrt(eps) * max(1, |x|)``
    where that vanishes, turned back where it would leave the bounds."""
    sign = 1.0 if x >= 0 else -1.0
    step = rel_step * sign * abs(x)
    if (x + step) - x == 0:
        step = np.sqrt(np.finfo(float).eps) * sign * max(1.0, abs(x))
    if not lower <= x + step <= upper:
        if abs(step) <= max(x - lower, upper - x):
            step = -step
        else:
            step = (upper - x) if upper - x >= x - lower else -(x - lower)
    return step


def _depth_derivative(stages, r0, t0, tau_a, tau_s, delta):
    r1, t1 = detected_on_grid(rerun_chain(stages, depths=(tau_a, tau_s)))
    return (r1 - r0) / delta, (t1 - t0) / delta


def _absorption_derivative(stages, r0, t0):
    """(dR/dtau_a, dT/dtau_a) on the grid."""
    delta = DEPTH_REL_STEP * np.maximum(stages.tau_a, DEPTH_STEP_FLOOR)
    return _depth_derivative(stages, r0, t0, stages.tau_a + delta, stages.tau_s, delta)


def _blend_column(stages, r0, t0, dr_dtau, dt_dtau):
    """(dR/dw, dT/dw) on the grid for the coefficient blend's weight w: through tau_a (the
    chain rule, with the absorption derivatives ``dr_dtau``, ``dt_dtau``) and through n(lambda)
    (a forward difference of the faces, or of the pile of plates)."""
    dk, dn = blend_derivative(stages)
    dtau = sum(getattr(stages.leaf, name) * dk[name] for name in CONSTITUENTS)
    dr, dt = dr_dtau * dtau, dt_dtau * dtau
    if "surface" in stages.effects or "plate_stack" in stages.effects:
        step = DEPTH_REL_STEP
        r1, t1 = detected_on_grid(rerun_chain(stages, index=stages.sub.refractive_index + step * dn))
        dr, dt = dr + (r1 - r0) / step, dt + (t1 - t0) / step
    return dr, dt


def _scattering_columns(stages, r0, t0, fields):
    """{field: (dR/dfield, dT/dfield) on the grid} for the scattering fields ``fields``."""
    tau_s = stages.tau_s
    delta = DEPTH_REL_STEP * np.maximum(tau_s, DEPTH_STEP_FLOOR)
    dr, dt = _depth_derivative(stages, r0, t0, stages.tau_a, tau_s + delta, delta)
    leaf, grid = stages.leaf, stages.sub.wavelength_nm
    per_field = {"scattering": (grid / REFERENCE_WAVELENGTH_NM) ** (-leaf.scattering_exponent),
                 "scattering_exponent": -tau_s * np.log(grid / REFERENCE_WAVELENGTH_NM)}
    return {f: (dr * per_field[f], dt * per_field[f]) for f in fields}
