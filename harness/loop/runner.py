"""The closed loop over a set of measured leaves, and its report (``python -m harness loop``).

For each leaf (no per-dataset tuning: the same settings for every leaf):

1. the *baseline*: the single-scattering slab (first order only, what POV-Ray's
   single-scattering scene computes) seen by an integrating sphere
   (``sphere_detection``), fitted by :func:`harness.loop.closed_loop.fit_leaf`;
2. the loop (:func:`harness.loop.closed_loop.closed_loop`) from the declared base
   ``multiple_scattering + sphere_detection``, adding effects of the library while
   each lowers the autocorrelation-corrected BIC and the blocked-CV error;
3. the PROSPECT-D anchor (:func:`harness.fit.prospect_anchor.invert_prospect`) on the
   same points, where the wavelengths are whole nm in 400-2500.

The evidence for the declared ``multiple_scattering`` step is its delta-BIC
against the baseline (both with the effective number of points of the
larger model's, the base's, residuals, as in the loop); it
has no CV score because it is declared, not selected.

Everything here but :func:`loop_engine` (which renders, or reads the render cache)
is pure: :func:`analyse_leaf` and :func:`run_leaves` compute; the report (rows,
text, figures, files) is :mod:`harness.report.loop`'s.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from harness.loop.closed_loop import ADAPTIVE_FREE, CANDIDATE_EFFECTS, CORRELATION_LENGTH_NM, STRUCTURE_RATIO, FitResult, \
    LoopResult, closed_loop, effective_points, fit_leaf
from harness.io.spectra import micrometre_hint
from harness.loop.calibration import CalibratedRetrieval, fit_calibrated
from harness.loop.noise import NOISE_FLOOR, NoiseEstimate, estimate_noise
from harness.model.biochemistry import DEFAULT_FREE, FREE_G
from harness.physics.adding_doubling import single_threaded_blas
from harness.progress import NO_PROGRESS, Progress

_log = logging.getLogger(__name__)

__all__ = ["BASE_EFFECTS", "BASELINE_EFFECTS", "ENGINES", "base_effects", "default_candidates", "MODELS", "QUANTITIES", "LeafInput", "LeafLoop", "LoopConfig",
           "analyse_leaf", "every_kth", "loop_engine", "run_leaves", "select_wavelengths"]

#: Retrieved quantity -> (LeafBiochemistry field, PROSPECT parameter, ANGERS column, unit).
QUANTITIES = {
    "Cab": ("chlorophyll", "cab", "leaf_chltot_per_area", "ug/cm2"),
    "Car": ("carotenoids", "car", "leaf_cartot_per_area", "ug/cm2"),
    "EWT": ("water", "cw", "leaf_water_thickness", "g/cm2"),
    "LMA": ("dry_matter", "cm", "leaf_mass_per_area", "g/cm2"),
}
BASELINE_EFFECTS = ("sphere_detection",)
BASE_EFFECTS = ("multiple_scattering", "sphere_detection")


#: Slab engines of the loop (``--engine``): POV-Ray's rendered table, or the adding-doubling table.
ENGINES = ("povray", "adding-doubling")
#: Leaf models of the loop (``--model``).  "fixed-g": g = 0.5, PROSPECT-D's refractive index,
#: the BIC's effective points from the lag-1 autocorrelation (the committed results).
#: "free-g": g and the surface's index scale fitted per leaf, one effective point per
#: :data:`harness.loop.closed_loop.CORRELATION_LENGTH_NM` (the same at any sampling step), candidates
#: cross-validated in BIC order until one passes, the search goes on while one passes (whatever
#: the noise ratio), and the pile of plates is tried above
#: :data:`harness.loop.closed_loop.STRUCTURE_RATIO` x the noise.
MODELS = ("fixed-g", "free-g")
#: What the free-g model fits at every stage beside the base: which published calibration of the
#: coefficients the leaf follows (:mod:`harness.loop.effects`, ``coefficient_blend``).
ADAPTIVE_BASE = ("coefficient_blend",)


def base_effects(model: str, baseline: bool = False) -> tuple[str, ...]:
    """The effects ``model`` fits before the loop adds any: the declared base (``baseline``:
    its single-scattering baseline), and for "free-g" also :data:`ADAPTIVE_BASE`."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    declared = BASELINE_EFFECTS if baseline else BASE_EFFECTS
    return declared + ADAPTIVE_BASE if model == "free-g" else declared


def default_candidates(model: str, engine: str) -> tuple[str, ...]:
    """Effects the loop may add by default: PROSPECT's plate interfaces, the instrument's bandpass
    and two layers; the free-g model also the pile of plates (``plate_stack``, the structure
    with no volume scattering), and with the adding-doubling engine the exact faces
    (``dielectric_faces``, which the POV-Ray tables do not hold)."""
    out = ("surface", "bandpass", "two_layer")
    if model == "free-g":
        out = ("plate_stack",) + out
    if model == "free-g" and engine == "adding-doubling":
        out = ("dielectric_faces",) + out
    return out


@dataclass(frozen=True)
class LoopConfig:
    """Settings shared by every leaf (no per-leaf or per-dataset tuning)."""

    step_nm: float = 5.0
    wl_min: float = 400.0
    wl_max: float = 2450.0
    candidates: tuple[str, ...] | None = None  # None: :func:`default_candidates` of model and engine
    cv_blocks: int = 5
    bic_threshold: float = 10.0
    cv_min_gain: float = 0.02
    max_steps: int = 5
    anchor: bool = True
    # multiple-scattering slab engine: "adding-doubling" (iadpython, tabulated: the engine the
    # independent-engine suite validates the loop with) or "povray" (POV-Ray's rendered tables)
    engine: str = "adding-doubling"
    # leaf model, one of MODELS: "free-g" holds on leaves from other engines and instruments
    # (false claims on the 40 nulls of results/loop-generalisation: 0% against 68% with "fixed-g")
    model: str = "free-g"
    # also retrieve each leaf with the calibrated two-layer slab (harness.loop.calibration.fit_calibrated):
    # on held-out ANGERS species it retrieves all four quantities better than the loop's own fit
    calibrated_retrieval: bool = True

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        if self.engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {self.engine!r}")
        if self.candidates is None:
            object.__setattr__(self, "candidates", default_candidates(self.model, self.engine))
        object.__setattr__(self, "candidates", tuple(self.candidates))
        if "dielectric_faces" in self.candidates and self.engine != "adding-doubling":
            raise ValueError("the candidate dielectric_faces is solved by adding-doubling: use engine adding-doubling")
        if not self.step_nm > 0:
            raise ValueError(f"step must be > 0 nm, got {self.step_nm}")
        if not 400.0 <= self.wl_min < self.wl_max <= 2500.0:
            raise ValueError(f"need 400 <= wl-min < wl-max <= 2500 nm, got {self.wl_min}, {self.wl_max}")
        bad = [e for e in self.candidates if e not in CANDIDATE_EFFECTS]
        if bad:
            raise ValueError(f"unknown candidate effects {bad}; known: {list(CANDIDATE_EFFECTS)}")


@dataclass(frozen=True)
class LeafInput:
    """One leaf's measurement (plain arrays and dicts: picklable for worker processes)."""

    sample_id: str
    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    truth: Mapping[str, float | None] = field(default_factory=dict)  # QUANTITIES keys
    sigma_r: np.ndarray | None = None  # standard error of the replicate mean, where the file has replicates
    sigma_t: np.ndarray | None = None

    @classmethod
    def from_spectra(cls, spectra) -> "LeafInput":
        md = spectra.metadata or {}
        truth = {}
        for q, (_, _, column, _) in QUANTITIES.items():
            value = md.get(column)
            truth[q] = None if value is None else float(value)
        sem_r, sem_t = spectra.reflectance_sem, spectra.transmittance_sem
        replicated = sem_r is not None and sem_t is not None
        return cls(spectra.sample_id, np.asarray(spectra.wavelength_nm, float),
                   np.asarray(spectra.reflectance, float), np.asarray(spectra.transmittance, float), truth,
                   np.asarray(sem_r, float) if replicated else None, np.asarray(sem_t, float) if replicated else None)

    def noise(self) -> NoiseEstimate:
        """The measurement's noise: replicate standard errors (never below the floor, since a
        few replicates can agree by chance), else :func:`harness.loop.noise.estimate_noise`."""
        if self.sigma_r is not None and self.sigma_t is not None:
            floor = lambda s: np.where(np.isfinite(s), np.maximum(s, NOISE_FLOOR), NOISE_FLOOR)  # noqa: E731
            return NoiseEstimate(floor(self.sigma_r), floor(self.sigma_t), "replicates")
        return estimate_noise(self.wavelength_nm, self.reflectance, self.transmittance)


def select_wavelengths(wavelength_nm, config: LoopConfig, valid=None) -> np.ndarray:
    """Boolean mask of the points fitted: for each node wl_min + k step in [wl_min, wl_max],
    the measured wavelength nearest to it within half a step (the lower of two at equal
    distance).

    A spectrum on the grid (1, 5, 10 nm, ...) gives its points on the nodes; one sampled
    at another step (2 or 3 nm) or irregularly (a grating spectrometer's pixels) gives
    about one point per step, at its own wavelengths (the model is evaluated there).
    ``valid``: points that may be chosen (default all; e.g. those with finite R and T).
    """
    wl = np.asarray(wavelength_nm, dtype=float)
    ok = np.isfinite(wl) if valid is None else np.asarray(valid, dtype=bool) & np.isfinite(wl)
    chosen = np.zeros(wl.shape, dtype=bool)
    candidates = np.flatnonzero(ok)
    if candidates.size == 0:
        return chosen
    candidates = candidates[np.argsort(wl[candidates], kind="stable")]
    at = wl[candidates]
    count = int(np.floor((config.wl_max - config.wl_min) / config.step_nm + 1e-9)) + 1
    nodes = config.wl_min + config.step_nm * np.arange(count)
    right = np.clip(np.searchsorted(at, nodes), 1, at.size - 1) if at.size > 1 else np.zeros(count, dtype=int)
    left = np.maximum(right - 1, 0)
    nearest = np.where(np.abs(at[right] - nodes) < np.abs(at[left] - nodes), right, left)
    close = np.abs(at[nearest] - nodes) <= config.step_nm / 2 + 1e-9
    inside = (at[nearest] >= config.wl_min - 1e-9) & (at[nearest] <= config.wl_max + 1e-9)
    chosen[candidates[nearest[close & inside]]] = True
    return chosen


def every_kth(ids: Sequence[str], n: int) -> list[str]:
    """``n`` ids spread over the sorted ``ids``: every k-th, k = len // n (deterministic)."""
    ids = sorted(ids)
    if n <= 0:
        raise ValueError(f"--leaves must be >= 1, got {n}")
    k = max(1, len(ids) // n)
    return ids[::k][:n]


@dataclass(frozen=True)
class LeafLoop:
    """Everything computed for one leaf."""

    leaf: LeafInput
    wavelength_nm: np.ndarray  # the points fitted
    reflectance: np.ndarray
    transmittance: np.ndarray
    baseline: FitResult
    loop: LoopResult
    anchor: object | None  # harness.fit.prospect_anchor.ProspectFit
    anchor_note: str
    seconds: float
    correlation_length_nm: float | None = None  # how the BIC counted points (None: lag-1)
    calibrated: CalibratedRetrieval | None = None  # the calibrated two-layer slab's retrieval, where asked for

    @property
    def base(self) -> FitResult:
        return self.loop.initial

    def stages(self) -> list[tuple[str, FitResult]]:
        """(label, fit): baseline, declared base, then one per accepted effect (the last is final)."""
        out = [("baseline", self.baseline), ("base", self.base)]
        for step in self.loop.steps:
            if step.accepted is not None:
                fit = next(s.fit for s in step.scores if s.effects[-1] == step.accepted)
                out.append((step.accepted, fit))
        return out

    def multiple_scattering_delta_bic(self) -> float:
        n_eff = effective_points(self.base, self.correlation_length_nm)
        return float(self.base.bic(n_eff) - self.baseline.bic(n_eff))


def analyse_leaf(leaf: LeafInput, config: LoopConfig, engine=None) -> LeafLoop:
    """Baseline, loop and anchor of one leaf (module docstring); ``engine``: the
    multiple-scattering slab engine (default None: adding-doubling tables interpolated
    in g, see :func:`loop_engine`).  BLAS runs on one thread (a fit's matrices are
    small: its threads only contend), as in a Dask worker."""
    with single_threaded_blas():
        return _analyse_leaf(leaf, config, engine)


def _analyse_leaf(leaf: LeafInput, config: LoopConfig, engine) -> LeafLoop:
    t0 = time.perf_counter()
    use = select_wavelengths(leaf.wavelength_nm, config,
                             valid=np.isfinite(leaf.reflectance) & np.isfinite(leaf.transmittance))
    if use.sum() < 20:
        raise ValueError(f"{leaf.sample_id}: only {int(use.sum())} finite points near the {config.step_nm:g} nm grid "
                         f"{config.wl_min:g}-{config.wl_max:g} nm (need >= 20){micrometre_hint(leaf.wavelength_nm)}")
    wl, r, t = leaf.wavelength_nm[use], leaf.reflectance[use], leaf.transmittance[use]
    full_noise = leaf.noise()
    noise = NoiseEstimate(full_noise.sigma_r[use], full_noise.sigma_t[use], full_noise.source)
    adaptive = config.model == "free-g"
    free = ADAPTIVE_FREE if adaptive else DEFAULT_FREE
    length = CORRELATION_LENGTH_NM if adaptive else None
    baseline = fit_leaf(wl, r, t, base_effects(config.model, baseline=True), free=FREE_G if adaptive else DEFAULT_FREE)
    loop = closed_loop(wl, r, t, base_effects=base_effects(config.model), candidates=config.candidates,
                       bic_threshold=config.bic_threshold, cv_blocks=config.cv_blocks,
                       cv_min_gain=config.cv_min_gain, max_steps=config.max_steps, engine=engine,
                       free=free, noise=noise, correlation_length_nm=length, cv_all=not adaptive,
                       stop_ratio=0.0 if adaptive else None,
                       structure_ratio=STRUCTURE_RATIO if adaptive else None)
    anchor, note = None, "not run"
    if config.anchor:
        from harness.fit.prospect_anchor import invert_prospect

        anchor, note = invert_prospect(wl, r, t, leaf.sample_id), "ok"
    calibrated = fit_calibrated(wl, r, t) if config.calibrated_retrieval else None
    return LeafLoop(leaf, wl, r, t, baseline, loop, anchor, note, time.perf_counter() - t0, length, calibrated)


def loop_engine(name: str, model: str, **forward_kwargs):
    """The multiple-scattering slab engine called ``name`` for the leaf ``model`` (no default: it
    must be the model of the :class:`LoopConfig` it runs with, whose default is "free-g").

    "povray": POV-Ray's rendered slab table (:class:`harness.render.slab_table.RenderedSlabTable`,
    rendered or read from the render cache) at g = 0.5 for "fixed-g"; for "free-g" one at every
    g of :data:`harness.physics.asymmetry_interpolation.G_NODES`, interpolated in g.
    "adding-doubling": None (the default engine of :func:`harness.loop.effects.simulate`:
    adding-doubling tables interpolated the same way, exact at g = 0.5).
    """
    if name not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {name!r}")
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if name == "adding-doubling":
        return None
    from harness.physics.asymmetry_interpolation import G_NODES, AsymmetryInterpolated
    from harness.render.slab_table import RenderedSlabTable

    if model == "fixed-g":
        return RenderedSlabTable.build(0.5, **forward_kwargs)
    return AsymmetryInterpolated({g: RenderedSlabTable.build(g, **forward_kwargs) for g in G_NODES})


def run_leaves(leaves: Sequence[LeafInput], config: LoopConfig, *, workers: int = 1, scheduler: str | None = None,
               engine=None, progress: Progress = NO_PROGRESS) -> list[LeafLoop]:
    """:func:`analyse_leaf` for each leaf, in input order, one Dask task per leaf.

    ``workers`` <= 1 and no ``scheduler`` (nor ``$POVLEAF_SCHEDULER``): in this process,
    one leaf after the other.  Otherwise :func:`harness.render.backend.get_backend` with one
    task per worker process at a time (a fit is CPU-bound Python): a LocalCluster of
    ``workers`` processes, or the cluster at ``scheduler``.  ``progress`` counts the
    finished leaves; each leaf's outcome is logged (INFO) to this module's logger.
    """
    from harness.render.backend import get_backend

    start = time.perf_counter()
    workers = max(workers, 1)
    progress.start(len(leaves), "leaves")
    try:
        with get_backend(scheduler, workers, threads=1, cluster=workers > 1 and len(leaves) > 1) as backend:
            results = backend.map(functools.partial(analyse_leaf, config=config, engine=engine), list(leaves),
                                  labels=[leaf.sample_id for leaf in leaves], progress=progress)
    finally:
        progress.close()
    _log.info(f"{len(results)} leaves, {time.perf_counter() - start:.0f} s")
    for result in results:
        _log.info(f"{result.leaf.sample_id}: added {', '.join(result.loop.added) or 'nothing'}; RMSE R "
                  f"{result.loop.final.rmse_r:.4f} T {result.loop.final.rmse_t:.4f}; {result.seconds:.1f} s")
    return results
