"""A forward model interpolated from a table of POV-Ray renders.

A multiple-scattering evaluation costs seconds of POV-Ray time (successive
orders, :mod:`harness.render.multiple_scattering`), and a per-wavelength fit of one leaf
needs tens of thousands of them.  The (R, T) of a homogeneous slab depend on
three numbers only -- optical thickness tau, single-scattering albedo omega and
the Henyey-Greenstein asymmetry g -- so a table rendered once over those three
and interpolated serves every fit that follows (HyperBlend 0.2 did the same with
its lookup table of Blender renders).

Axes: ``ln tau`` (:data:`TABLE_TAU` = 0.02-12: the physical parameterisation's
reach, tau_a, tau_s <= 6 each), ``u = sqrt(1 - omega)`` (R is close to linear in
u near omega = 1, as diffusion theory says) and ``x = -ln(1 - g)``.  Tabulated
values: the reflectance and transmittance factors as :func:`harness.render.forward.forward`
returns them (T without the unscattered beam, which neither detector counts).

Interpolation (cubic tensor-product splines, ``scipy.interpolate.RegularGridInterpolator``):
for the nadir detector, of ``ln(V / V1)``, the rendered value over the
closed-form first order (:func:`harness.physics.single_scattering.slab_single_scattering`),
which is multiplied back exactly.  The first order carries the nadir phase
factors (1 - g) / (1 + g)^2 and (1 + g) / (1 - g)^2, which change 20,000-fold
from g = 0 to 0.99; in x their logarithms are close to linear, and the ratio
takes out the half-float rounding of the renders, which is relative (on a
single-scattering table of 5 x 4 x 4 nodes, interpolating V itself was off by
up to 0.37 in T where T <= 1; the ratio is off by 1e-3 relative).  Where V1 = 0
(omega = 0) the ratio is 1.  For the hemispherical detector, of V itself.  At
the nodes the model returns the rendered values.  Below tau = 0.02 the ratio is
that of tau = 0.02; up to :data:`EXTRAPOLATION` above the last tau node (an
optimiser's difference step at the bound) the splines are extrapolated, beyond
that the model refuses.

The table is built by :meth:`TabulatedModel.build` through :func:`harness.render.forward.forward`,
node by node, so its renders are cached like any other: the first build renders (for the
10 x 9 x 7 multiple-scattering table about 20 min on 2 cores from an empty cache), later
builds read the cache.  A multiple-scattering table is cheaper read from the orders of its
conservative slabs (:func:`harness.render.order_table.build_tabulated_model`, the
reproduction's): every albedo node then costs nothing, on the denser :data:`ORDER_AXES`.
:meth:`TabulatedModel.check` renders held-out slabs and reports the interpolation
error (``results/reproduce-*/table_check.csv``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from harness.render.cache import RenderCache, cache_key, default_cache_dir
from harness.model.params import MAX_ABS_ASYMMETRY, LeafParams
from harness.model.result import ReflectanceTransmittance
from harness.physics.single_scattering import slab_single_scattering
from harness.tools import rmse

__all__ = [
    "EXTRAPOLATION",
    "ORDER_AXES",
    "ORDER_AXES_G",
    "ORDER_AXES_TAU",
    "ORDER_AXES_U",
    "TABLE_G",
    "TABLE_TAU",
    "TABLE_U",
    "TableAxes",
    "TableCheck",
    "TabulatedModel",
    "held_out_slabs",
    "rendered_values",
    "slab_coordinates",
]

#: Optical thickness nodes (log-spaced), unitless.
TABLE_TAU = np.geomspace(0.02, 12.0, 10)
#: u = sqrt(1 - albedo) nodes: albedo 1 (u = 0) to 0 (u = 1).
TABLE_U = np.linspace(0.0, 1.0, 9)
#: Henyey-Greenstein asymmetry nodes, denser towards HyperBlend's upper limit.
TABLE_G = np.array([0.0, 0.25, 0.5, 0.7, 0.85, 0.95, MAX_ABS_ASYMMETRY])
#: The axes of a table read from rendered orders (:func:`harness.render.order_table.build_tabulated_model`):
#: an albedo node costs no render there, so u is dense; 19 tau nodes over the same range and 10
#: g nodes.  Measured on a smooth stand-in (adding-doubling's delta-M orders above the exact first
#: order, at 300 random slabs of g <= 0.8, 2026-12-21): the splines of the 10 x 9 x 7 table are
#: off by RMSE 6.6e-4 (R), 9.7e-4 (T); with these axes by 2e-5 and 3e-5, g being the last
#: axis to refine (19 x 33 with the 7 g nodes: 1.0e-4, 3.0e-4).
ORDER_AXES_TAU = np.geomspace(0.02, 12.0, 19)
ORDER_AXES_U = np.linspace(0.0, 1.0, 33)
ORDER_AXES_G = np.array([0.0, 0.15, 0.3, 0.45, 0.6, 0.7, 0.8, 0.88, 0.95, MAX_ABS_ASYMMETRY])
#: Largest relative step beyond the last tau node that is extrapolated.
EXTRAPOLATION = 0.05


@dataclass(frozen=True)
class TableAxes:
    """The tabulation grid: optical thickness, sqrt(1 - albedo), asymmetry (all unitless)."""

    tau: np.ndarray = field(default_factory=lambda: TABLE_TAU.copy())
    u: np.ndarray = field(default_factory=lambda: TABLE_U.copy())
    g: np.ndarray = field(default_factory=lambda: TABLE_G.copy())

    def __post_init__(self):
        for name in ("tau", "u", "g"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.ndim != 1 or a.size < 4 or np.any(np.diff(a) <= 0):
                raise ValueError(f"table axis {name} needs >= 4 increasing nodes, got {a}")
            object.__setattr__(self, name, a)
        if self.tau[0] <= 0 or not (self.u[0] == 0.0 and self.u[-1] == 1.0):
            raise ValueError("tau nodes must be > 0 and u nodes must run from 0 to 1")
        if self.g[0] < 0 or self.g[-1] > MAX_ABS_ASYMMETRY:
            raise ValueError(f"g nodes must lie in [0, {MAX_ABS_ASYMMETRY}]")

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.tau.size, self.u.size, self.g.size

    def slabs(self) -> LeafParams:
        """Every node as a unit-thickness slab, in C order of (tau, u, g)."""
        tau, u, g = (a.reshape(-1) for a in np.meshgrid(self.tau, self.u, self.g, indexing="ij"))
        albedo = 1.0 - u**2
        return LeafParams(sigma_a=tau * (1.0 - albedo), sigma_s=tau * albedo, g=g)


#: :class:`TableAxes` of :data:`ORDER_AXES_TAU`, :data:`ORDER_AXES_U`, :data:`ORDER_AXES_G`.
ORDER_AXES = TableAxes(ORDER_AXES_TAU, ORDER_AXES_U, ORDER_AXES_G)


def slab_coordinates(params: LeafParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tau, u, g) of each slab: optical thickness, sqrt(1 - albedo), asymmetry."""
    return params.optical_thickness, np.sqrt(np.clip(1.0 - params.albedo, 0.0, 1.0)), np.asarray(params.g, dtype=float)


def rendered_values(params: LeafParams, scattering: str, detector: str, **forward_kwargs) -> ReflectanceTransmittance:
    """:func:`harness.render.forward.forward` of a whole table, itself cached as one entry.

    The renders of a multiple-scattering table are cached one by one anyway, but
    reading some 600 of them back and redoing the orders' arithmetic takes minutes;
    the entry keyed by the slabs, the settings, the scene files and the POV-Ray
    version makes a rebuild instant.  A cache hit returns no render records.
    """
    from harness.render import povray
    from harness.render.forward import forward
    from harness.render.multiple_scattering import OrdersQuality
    from harness.scene.batch import SCENE_DIR, MediaQuality, scene_files_digest

    if forward_kwargs.get("cache") is None:
        forward_kwargs["cache"] = RenderCache(default_cache_dir())
    cache = forward_kwargs["cache"]
    key = cache_key({
        "table_of": [params.sigma_a.tolist(), params.sigma_s.tolist(), params.g.tolist(), params.thickness.tolist()],
        "scattering": scattering, "detector": detector,
        "quality": asdict(forward_kwargs.get("quality") or MediaQuality()),
        "orders": asdict(forward_kwargs.get("orders") or OrdersQuality()),
        "scene_files": scene_files_digest(SCENE_DIR), "povray": povray.povray_version(),
    })
    stored = cache.get(key)
    if stored is not None:
        return ReflectanceTransmittance(stored["reflectance"], stored["transmittance"])
    out = forward(params, scattering=scattering, detector=detector, **forward_kwargs)
    cache.put(key, {"reflectance": out.reflectance, "transmittance": out.transmittance})
    return out


def _log_ratio(values: np.ndarray, first: np.ndarray) -> np.ndarray:
    """ln(values / first); 0 where the first order vanishes (no scattering)."""
    positive = first > 0
    ratio = np.divide(np.maximum(values, 1e-300), first, out=np.ones_like(first), where=positive)
    return np.log(ratio)


@dataclass(frozen=True)
class TableCheck:
    """Interpolated against rendered (R, T) at held-out slabs: the table's error budget."""

    params: LeafParams
    rendered_r: np.ndarray
    rendered_t: np.ndarray
    interpolated_r: np.ndarray
    interpolated_t: np.ndarray

    @property
    def max_error(self) -> tuple[float, float]:
        return (float(np.abs(self.interpolated_r - self.rendered_r).max()),
                float(np.abs(self.interpolated_t - self.rendered_t).max()))

    @property
    def max_error_leaf_range(self) -> tuple[float, float]:
        """Largest |error| where the rendered R and T are both <= 1 (a leaf's targets; nadir
        factors of strongly forward-scattering slabs exceed 1)."""
        inside = (self.rendered_r <= 1.0) & (self.rendered_t <= 1.0)
        if not inside.any():
            return float("nan"), float("nan")
        return (float(np.abs(self.interpolated_r - self.rendered_r)[inside].max()),
                float(np.abs(self.interpolated_t - self.rendered_t)[inside].max()))

    @property
    def max_relative_error(self) -> tuple[float, float]:
        def worst(a, b):
            return float((np.abs(a - b) / np.abs(b).clip(1e-12))[np.abs(b) > 1e-6].max())
        return worst(self.interpolated_r, self.rendered_r), worst(self.interpolated_t, self.rendered_t)

    @property
    def rms_error(self) -> tuple[float, float]:
        return rmse(self.interpolated_r - self.rendered_r), rmse(self.interpolated_t - self.rendered_t)


@dataclass(frozen=True)
class TabulatedModel:
    """(R, T) of slabs interpolated from rendered nodes; call it like a forward model.

    ``reflectance`` and ``transmittance``: (tau, u, g) arrays of the rendered nodes.
    ``scattering``, ``detector``: what was rendered (:func:`harness.render.forward.forward`).
    ``render_seconds``: wall time of the build (short when the renders were cached).
    """

    axes: TableAxes
    reflectance: np.ndarray
    transmittance: np.ndarray
    scattering: str
    detector: str
    render_seconds: float
    renders: tuple = ()

    def __post_init__(self):
        for name in ("reflectance", "transmittance"):
            if np.asarray(getattr(self, name)).shape != self.axes.shape:
                raise ValueError(f"{name} must have the table's shape {self.axes.shape}")
        points = (np.log(self.axes.tau), self.axes.u, -np.log1p(-self.axes.g))
        first = self._first_order(self.axes.slabs())
        for name, values, v1 in (("_r", self.reflectance, first[0]), ("_t", self.transmittance, first[1])):
            if v1 is not None:
                values = _log_ratio(values, v1.reshape(self.axes.shape))
            spline = RegularGridInterpolator(points, values, method="cubic", bounds_error=False, fill_value=None)
            object.__setattr__(self, name, spline)

    @classmethod
    def build(cls, scattering: str = "multiple", detector: str = "nadir", axes: TableAxes | None = None,
              **forward_kwargs) -> "TabulatedModel":
        """Render every node with :func:`harness.render.forward.forward` (kwargs: cache, workers, ...)."""
        axes = axes or TableAxes()
        start = time.perf_counter()
        out = rendered_values(axes.slabs(), scattering, detector, **forward_kwargs)
        seconds = time.perf_counter() - start
        return cls(axes, out.reflectance.reshape(axes.shape), out.transmittance.reshape(axes.shape),
                   scattering, detector, seconds, tuple(getattr(out, "renders", ())))

    def __call__(self, params: LeafParams) -> ReflectanceTransmittance:
        tau, u, g = slab_coordinates(params)
        if np.any(tau > self.axes.tau[-1] * (1 + EXTRAPOLATION)):
            raise ValueError(f"optical thickness above the table's {self.axes.tau[-1]:g}: "
                             f"{float(tau.max()):g}; build a table with larger tau nodes")
        if np.any((g < self.axes.g[0]) | (g > self.axes.g[-1])):
            raise ValueError(f"g outside the table's [{self.axes.g[0]:g}, {self.axes.g[-1]:g}]")
        x = np.column_stack([np.log(np.maximum(tau, self.axes.tau[0])), u, -np.log1p(-g)])
        first = self._first_order(params)
        values = []
        for spline, v1 in zip((self._r, self._t), first):
            v = spline(x)
            values.append(np.maximum(v, 0.0) if v1 is None else v1 * np.exp(v))
        return ReflectanceTransmittance(*values)

    def _first_order(self, params: LeafParams) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(R1, T1): the exact first order where it is known in closed form (nadir), else (None, None)."""
        if self.detector != "nadir":
            return None, None
        first = slab_single_scattering(params)
        return first.reflectance, first.transmittance

    def check(self, params: LeafParams, **forward_kwargs) -> TableCheck:
        """Render ``params`` for real (same scattering and detector) and compare."""
        from harness.render.forward import forward

        rendered = forward(params, scattering=self.scattering, detector=self.detector, **forward_kwargs)
        inter = self(params)
        return TableCheck(params, rendered.reflectance, rendered.transmittance, inter.reflectance,
                          inter.transmittance)


def held_out_slabs(n: int, axes: TableAxes | None = None, seed: int = 7) -> LeafParams:
    """``n`` slabs drawn uniformly in (ln tau, u, g) inside the table, away from its nodes."""
    axes = axes or TableAxes()
    rng = np.random.default_rng(seed)
    tau = np.exp(rng.uniform(np.log(axes.tau[0]), np.log(axes.tau[-1]), n))
    u = rng.uniform(0.0, 1.0, n)
    g = rng.uniform(axes.g[0], axes.g[-1], n)
    albedo = 1.0 - u**2
    return LeafParams(sigma_a=tau * (1.0 - albedo), sigma_s=tau * albedo, g=g)
