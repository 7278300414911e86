"""The PROSPECT anchor: a PROSPECT-D inversion of measured leaves with ``prosail.run_prospect``.

PROSPECT-D (Féret et al. 2017, Remote Sens. Environ. 193, 204-215; the plate
model of Jacquemoud & Baret 1990) is inverted per leaf by bounded least squares
(scipy ``least_squares``, trust-region reflective) on R and T at all measured
wavelengths, over N (structure), Cab, Car (ug/cm2), Cbrown (-), Cw (cm), Cm
(g/cm2) and Anth (ug/cm2).  The spectrally constrained slab fit of
:mod:`harness.loop.closed_loop` is judged against this: same leaves, same residual
definition, same retrieval statistics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from harness.model.regions import domain_points
from harness.tools import rmse
from scipy.optimize import least_squares

__all__ = [
    "BOUNDS",
    "PARAMETERS",
    "PROSPECT_WAVELENGTH_NM",
    "ProspectFit",
    "SCALES",
    "START",
    "SUBDOMAIN_PARAMETERS",
    "invert_prospect",
    "invert_prospect_subdomain",
    "prospect_rt",
]

#: Parameter order, start values, bounds and scales of the inversion.
PARAMETERS = ("n", "cab", "car", "cbrown", "cw", "cm", "ant")
START = {"n": 1.5, "cab": 40.0, "car": 8.0, "cbrown": 0.0, "cw": 0.012, "cm": 0.005, "ant": 0.5}
BOUNDS = {"n": (1.0, 3.5), "cab": (0.0, 150.0), "car": (0.0, 40.0), "cbrown": (0.0, 4.0),
          "cw": (0.0, 0.08), "cm": (0.0, 0.04), "ant": (0.0, 20.0)}
SCALES = {"n": 0.5, "cab": 30.0, "car": 8.0, "cbrown": 0.3, "cw": 0.01, "cm": 0.005, "ant": 2.0}
#: Fitted again on 1700-2400 nm by :func:`invert_prospect_subdomain`: structure, water, dry matter.
SUBDOMAIN_PARAMETERS = ("n", "cw", "cm")
#: PROSPECT-D's wavelengths, nm.
PROSPECT_WAVELENGTH_NM = np.arange(400.0, 2501.0)


@dataclass(frozen=True)
class ProspectFit:
    """One leaf inverted with PROSPECT-D.

    ``values``: {parameter: value} in PROSPECT units; ``model_r``, ``model_t`` at
    the measured wavelengths; ``rmse_r``, ``rmse_t`` over the points fitted;
    ``seconds``: wall time; ``evaluations``: PROSPECT runs.
    """

    sample_id: str
    values: dict
    wavelength_nm: np.ndarray
    model_r: np.ndarray
    model_t: np.ndarray
    rmse_r: float
    rmse_t: float
    seconds: float
    evaluations: int
    success: bool


def invert_prospect_subdomain(wavelength_nm, reflectance, transmittance, whole: ProspectFit) -> ProspectFit | None:
    """PROSPECT-D inverted again on 1700-2400 nm alone, from the whole spectrum's fit ``whole``.

    Water (``cw``) and dry matter (``cm``) are best retrieved there (Féret et al. 2019; the
    ``prospect`` R package's ``Invert_PROSPECT_OPT``); the pigments absorb nothing there and
    keep ``whole``'s values.  None where the leaf has fewer than
    :data:`harness.model.regions.MIN_DOMAIN_WAVELENGTHS` wavelengths there.

    Parameters
    ----------
    wavelength_nm, reflectance, transmittance : array_like
        The leaf (nm; unitless).
    whole : ProspectFit
        :func:`invert_prospect` of the same leaf.

    Returns
    -------
    ProspectFit or None
        The refit; its ``values`` hold every parameter, the pigments as in ``whole``.

    References
    ----------
    J.-B. Féret et al. (2019), Estimating leaf mass per area and equivalent water thickness
    based on leaf optical properties: Potential and limitations of physical modeling and
    machine learning, Remote Sens. Environ. 231, 110959.
    """
    inside = domain_points(wavelength_nm, reflectance, transmittance)
    if inside is None:
        return None
    return invert_prospect(wavelength_nm, reflectance, transmittance, whole.sample_id, mask=inside,
                           start=whole.values, free=SUBDOMAIN_PARAMETERS)


def prospect_rt(values: dict, wavelength_nm) -> tuple[np.ndarray, np.ndarray]:
    """PROSPECT-D R and T at ``wavelength_nm`` (400-2500 nm) for ``values``.

    prosail computes them at every whole nm; whole-nm wavelengths read those values, others
    interpolate linearly between the two neighbours (PROSPECT's coefficients are tabulated
    at 1 nm, so the spectrum has no finer structure to lose)."""
    import prosail

    grid, r, t = prosail.run_prospect(values["n"], values["cab"], values["car"], values["cbrown"],
                                      values["cw"], values["cm"], ant=values["ant"], prospect_version="D")
    wl = np.asarray(wavelength_nm, dtype=float)
    if np.all(np.abs(wl - np.rint(wl)) <= 1e-9):
        index = np.rint(wl - 400.0).astype(int)
        return r[index], t[index]
    grid = np.asarray(grid, dtype=float)
    return np.interp(wl, grid, r), np.interp(wl, grid, t)


def invert_prospect(wavelength_nm, reflectance, transmittance, sample_id: str = "", mask=None,
                    start: dict | None = None, free=PARAMETERS) -> ProspectFit:
    """Least-squares PROSPECT-D inversion of one leaf (module docstring).

    ``mask``: the points to fit (default every finite one); ``start``: initial values
    (default :data:`START`); ``free``: the parameters fitted, the others held at ``start``.
    """
    t0 = time.perf_counter()
    wl = np.asarray(wavelength_nm, dtype=float)
    if not np.isfinite(wl).all() or wl.min() < 400 or wl.max() > 2500:
        raise ValueError("PROSPECT-D runs at 400-2500 nm")
    unknown = [p for p in free if p not in PARAMETERS]
    if unknown or not free:
        raise ValueError(f"free must name some of {PARAMETERS}, got {tuple(free)}")
    r = np.asarray(reflectance, dtype=float)
    t = np.asarray(transmittance, dtype=float)
    use = np.isfinite(r) & np.isfinite(t)
    if mask is not None:
        use &= np.asarray(mask, dtype=bool)
    fitted = tuple(p for p in PARAMETERS if p in free)
    scale = np.array([SCALES[p] for p in fitted])
    lower = np.array([BOUNDS[p][0] for p in fitted]) / scale
    upper = np.array([BOUNDS[p][1] for p in fitted]) / scale
    first = {**START, **(start or {})}
    x0 = np.clip(np.array([first[p] for p in fitted]) / scale, lower, upper)
    counter = [0]

    def values_of(x):
        return {**{p: float(first[p]) for p in PARAMETERS}, **dict(zip(fitted, np.clip(x, lower, upper) * scale))}

    def residuals(x):
        counter[0] += 1
        mr, mt = prospect_rt(values_of(x), wl[use])
        return np.concatenate([mr - r[use], mt - t[use]])

    solution = least_squares(residuals, x0, bounds=(lower, upper), method="trf", diff_step=1e-4, max_nfev=400)
    values = {k: float(v) for k, v in values_of(solution.x).items()}
    mr, mt = prospect_rt(values, wl)
    rr, tt = (mr - r)[use], (mt - t)[use]
    return ProspectFit(sample_id, values, wl, mr, mt, rmse(rr), rmse(tt), time.perf_counter() - t0, counter[0],
                       bool(solution.success))
