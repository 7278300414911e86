"""Reproduce HyperBlend's per-wavelength fit (Riihiaho et al. 2022, section 2.2 and Figures 3-6).

:func:`reproduce` fits every wavelength of every leaf of a target set, for each
scattering model and parameterisation asked for, and returns a
:class:`Reproduction`: values only.  :mod:`harness.report.reproduce` turns it into
matplotlib figures, CSV rows and markdown (``python -m harness reproduce``).

All leaves and wavelengths of one (scattering, parameterisation) pair are one
batched inversion (:func:`harness.fit.inversion.invert`): each optimiser iteration
is one forward call for the whole leaf set.  Per pair the steps are

1. a coarse grid of real renders (:class:`harness.fit.inversion.RenderedGrid`),
2. the starting-guess polynomials from synthetic targets r = t = (1 - a) / 2
   (Figure 3; each synthetic target started from the grid),
3. the fit of the leaf set, started from the grid (default; steps 2 and 3 then
   share their batches) or, as in the paper, from the polynomials,
4. the degeneracy experiment: converged targets refitted from random starts,
5. the parameter surfaces (:mod:`harness.fit.surfaces`): a lattice of (r, t)
   fitted from the polynomials, HyperBlend 0.2's surface functions, the
   lookup table, and their comparison with exact optimisation.

Cost: single scattering renders about 5,000 evaluations a second, so a
28-leaf, 5 nm reproduction takes minutes.  Multiple scattering
(``scattering=("single", "multiple")``) costs about 1 s per evaluation on 2
cores, so by default (``multiple_model="table"``) it is fitted on a
:class:`harness.render.tabulated.TabulatedModel` of 19 tau x 33 albedo x 10 g nodes read from
the rendered orders of its 19 x 10 conservative slabs
(:func:`harness.render.order_table.build_tabulated_model`: every albedo from one set of orders,
then cached), checked against held-out renders and against fitted points rendered for real;
``multiple_model="render"`` renders every evaluation.
HyperBlend's own scene settings are rendered one by one on a few slabs
(:mod:`harness.render.hyperblend_profile`).

Targets: the ANGERS leaves (:func:`harness.io.spectra.read_angers`) when a folder is
given or found, else the embedded PROSPECT-D set
(:mod:`harness.io.prospect_targets`), which needs nothing outside the repository;
or the user's own spectra files (``targets="files"``, ``target_files``: one leaf
a file, in any format of :func:`harness.io.spectra.read_spectra`).
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from harness.tools import rmse
from harness.model.hyperblend import Parameterisation, parameterisation as get_parameterisation
from harness.fit.inversion import (
    CONVERGED,
    CountingModel,
    InversionResult,
    RenderedGrid,
    StartingGuess,
    closed_form_model,
    invert,
    make_model,
    polynomials_from_fit,
    starting_guess_targets,
)
from harness.model.params import LeafParams
from harness.scene.batch import MediaQuality
from harness.io.spectra import Spectra, read_angers, read_spectra
from harness.render.hyperblend_profile import PROFILE_SLABS, setting_effects
from harness.render.order_table import build_tabulated_model
from harness.render.tabulated import TabulatedModel, held_out_slabs
from harness.progress import NO_PROGRESS, Progress

_log = logging.getLogger(__name__)

__all__ = ["MIN_SURFACE_POINTS", "SEARCHES", "TARGET_SETS", "DegeneracyExperiment", "ModelRun", "ReproduceConfig",
           "Reproduction", "StageProgress", "TargetSet", "default_angers_dir", "degeneracy_experiment", "forward_model",
           "load_targets", "reproduce"]

#: Values of :attr:`ReproduceConfig.targets`.
TARGET_SETS = ("auto", "angers", "prospect", "files")
#: Values of :attr:`ReproduceConfig.search`.
SEARCHES = ("renders", "closed-form")
#: Fewest converged lattice points that make parameter surfaces.
MIN_SURFACE_POINTS = 12


def default_angers_dir() -> Path:
    """``$ANGERS_DIR``, else ``../shared/data/angers`` beside the checkout."""
    if "ANGERS_DIR" in os.environ:
        return Path(os.environ["ANGERS_DIR"])
    return Path(__file__).resolve().parents[3] / "shared" / "data" / "angers"


@dataclass(frozen=True)
class ReproduceConfig:
    """What to reproduce.  ``targets``: "auto" (ANGERS if found, else PROSPECT-D), "angers", "prospect",
    or "files": the leaves of ``target_files`` (read with ``columns`` and ``scale``, see
    :func:`harness.io.spectra.read_spectra`)."""

    targets: str = "auto"
    target_files: tuple[Path, ...] = ()
    columns: object = None  # Mapping role -> header for plain tables, or None (the usual spellings)
    scale: float | None = None  # factor for the files' R and T (0.01: percent), None: 1
    angers_dir: Path | None = None
    leaves: int = 28
    step_nm: float = 5.0
    wavelength_min: float = 400.0
    wavelength_max: float = 2300.0
    scattering: tuple[str, ...] = ("single",)  # add "multiple" explicitly: ~1-3 s per evaluation on 2 cores
    parameterisations: tuple[str, ...] = ("hyperblend", "physical")
    start: str = "grid"
    # single scattering's fits: "renders" (every iteration rendered) or "closed-form" (searched on the
    # closed form and corrected by renders, harness.fit.space_mapping); multiple scattering keeps its model
    search: str = "renders"
    tol: float = 2.5e-4
    max_iterations: int = 30
    quality: MediaQuality = field(default_factory=MediaQuality)
    workers: int | None = None
    cache: object = None  # RenderCache or None (forward's default)
    surfaces: bool = True  # parameter surfaces, lookup table and the inversion comparison
    comparison_targets: int = 200
    lattice_step: tuple[float, float] = (0.005, 0.02)  # (r, t) spacing of the surface lattice
    degeneracy_starts: int = 6  # random starts per target in the degeneracy experiment (0: none)
    grid_depths: tuple[float, ...] | None = None  # start grid optical depths (None: inversion.GRID_DEPTHS)
    grid_g: tuple[float, ...] | None = None  # start grid asymmetries (None: inversion.GRID_G)
    detector: str = "nadir"  # multiple scattering's detector: "nadir" (HyperBlend) or "hemispherical"
    multiple_model: str = "table"  # "table": interpolate rendered nodes (harness.render.tabulated); "render": every evaluation
    table_check_slabs: int = 24  # held-out slabs rendered to measure the table's interpolation error
    fit_check_points: int = 32  # fitted (leaf, wavelength) points per table run rendered for real
    scheduler: str | None = None  # Dask scheduler for the renders (None: $POVLEAF_SCHEDULER or in process)
    profile_effects: bool = True  # render harness.render.hyperblend_profile's settings one by one on PROFILE_SLABS

    def __post_init__(self):
        if self.targets not in TARGET_SETS:
            raise ValueError(f"targets must be one of {TARGET_SETS}, got {self.targets!r}")
        if (self.targets == "files") != bool(self.target_files):
            raise ValueError('target files go with targets="files", and targets="files" needs at least one file')
        if self.multiple_model not in ("table", "render"):
            raise ValueError(f"multiple_model must be table or render, got {self.multiple_model!r}")
        if self.start not in ("grid", "polynomial"):
            raise ValueError(f"start must be grid or polynomial, got {self.start!r}")
        if self.search not in SEARCHES:
            raise ValueError(f"search must be one of {SEARCHES}, got {self.search!r}")
        if self.leaves < 1 or self.step_nm <= 0 or self.wavelength_max < self.wavelength_min:
            raise ValueError("need leaves >= 1, step_nm > 0 and wavelength_max >= wavelength_min")
        for p in self.parameterisations:
            get_parameterisation(p)


@dataclass(frozen=True, eq=False)
class TargetSet:
    """L leaves' R and T on W common wavelengths."""

    description: str
    source: str  # "angers", "prospect" or "files"
    ids: tuple[str, ...]
    wavelength_nm: np.ndarray  # (W,)
    reflectance: np.ndarray  # (L, W)
    transmittance: np.ndarray  # (L, W)

    @property
    def shape(self) -> tuple[int, int]:
        return self.reflectance.shape


def load_targets(config: ReproduceConfig) -> TargetSet:
    """The leaf set of ``config``, sampled at its wavelengths."""
    wavelengths = np.arange(config.wavelength_min, config.wavelength_max + 1e-9, config.step_nm)
    directory = Path(config.angers_dir) if config.angers_dir else default_angers_dir()
    use_angers = config.targets == "angers" or (config.targets == "auto" and (directory / "metadata.csvy").is_file())
    if config.targets == "files":
        leaves = [read_spectra(path, columns=config.columns, scale=config.scale) for path in config.target_files]
        seen = {}
        for path, leaf in zip(config.target_files, leaves):
            if leaf.sample_id in seen:
                raise ValueError(f"{seen[leaf.sample_id]} and {path} are both leaf {leaf.sample_id!r}: "
                                 "a leaf set needs distinct sample ids")
            seen[leaf.sample_id] = path
        names = ", ".join(Path(p).name for p in config.target_files)
        description = f"{len(leaves)} leaves from spectra files ({names})"
        source = "files"
    elif use_angers:
        ids = sorted(p.stem for p in (directory / "spectra").glob("*.csvy"))[: config.leaves]
        if not ids:
            raise FileNotFoundError(f"no ANGERS spectra under {directory / 'spectra'}")
        leaves = read_angers(directory, ids)
        species = sorted({str(s.metadata.get("scientific_name", "?")) for s in leaves})
        description = (f"{len(leaves)} ANGERS 2003 leaves (first by id: {ids[0]}..{ids[-1]}; "
                       f"species: {', '.join(species)})")
        source = "angers"
    else:
        from harness.io.prospect_targets import prospect_leaves

        leaves = prospect_leaves(config.leaves)
        description = f"{len(leaves)} PROSPECT-D leaves (prosail.run_prospect, seeded biochemistry)"
        source = "prospect"
    r = np.stack([_sample(s, s.reflectance, wavelengths) for s in leaves])
    t = np.stack([_sample(s, s.transmittance, wavelengths) for s in leaves])
    return TargetSet(description, source, tuple(s.sample_id for s in leaves), wavelengths, r, t)


def _sample(spectra: Spectra, values: np.ndarray, wavelengths: np.ndarray) -> np.ndarray:
    """Values at ``wavelengths``: exact where measured there (NaN stays NaN), else interpolated."""
    wl = spectra.wavelength_nm
    if wavelengths.min() < wl.min() or wavelengths.max() > wl.max():
        raise ValueError(f"{spectra.sample_id} ({spectra.source}): wavelengths {wavelengths.min():g}-"
                         f"{wavelengths.max():g} nm asked for, outside the data's {wl.min():g}-{wl.max():g} nm "
                         "(choose the range with wavelength_min/max, --wl-min/--wl-max)")
    i = np.clip(np.searchsorted(wl, wavelengths), 0, wl.size - 1)
    exact = np.isclose(wl[i], wavelengths, rtol=0, atol=1e-9)
    good = np.isfinite(values)
    out = np.interp(wavelengths, wl[good], values[good])
    return np.where(exact, values[i], out)


@dataclass(frozen=True, eq=False)
class ModelRun:
    """One (scattering model, parameterisation) fit of the whole target set."""

    scattering: str
    parameterisation: Parameterisation
    grid: RenderedGrid
    starting_guess: StartingGuess
    fit: InversionResult  # flat: leaf-major, L * W problems
    shape: tuple[int, int]  # (L, W)
    wall_s: float  # grid + polynomials + fit
    fit_wall_s: float
    forward_calls: int
    evaluations: int
    renders: tuple = ()
    surface_data: object = None  # harness.fit.surfaces.SurfaceData
    surface_model: object = None  # harness.fit.surfaces.SurfaceModel
    table: object = None  # harness.fit.surfaces.ParameterTable
    comparison: object = None  # harness.fit.surfaces.Comparison
    inverse_table: object = None  # harness.fit.inverse_table.InverseTable (None: no cheap model to build it on)
    surfaces_wall_s: float = 0.0
    degeneracy: object = None  # Degeneracy experiment: see degeneracy_experiment
    transport_renders: int = 0  # multiple-scattering transport renders (not in ``renders``)
    table_check: object = None  # harness.render.tabulated.TableCheck when the model was a rendered table
    table_seconds: float = 0.0  # wall time of building that table (renders, or reading them from the cache)
    fit_check: object = None  # harness.render.tabulated.TableCheck of fitted points rendered for real

    def per_leaf(self, values) -> np.ndarray:
        """(L, W[, ...]) view of a flat per-problem array."""
        values = np.asarray(values)
        return values.reshape(self.shape + values.shape[1:])

    @property
    def sim_r(self) -> np.ndarray:
        return self.per_leaf(self.fit.reflectance)

    @property
    def sim_t(self) -> np.ndarray:
        return self.per_leaf(self.fit.transmittance)

    def leaf_rmse(self) -> tuple[np.ndarray, np.ndarray]:
        """(L,) RMSE of R and of T of each leaf."""
        er, et = self.per_leaf(self.fit.error_r), self.per_leaf(self.fit.error_t)
        return rmse(er, axis=1), rmse(et, axis=1)

    @property
    def label(self) -> str:
        return f"{self.scattering} scattering, {self.parameterisation.name}"


@dataclass(frozen=True, eq=False)
class Reproduction:
    config: ReproduceConfig
    targets: TargetSet
    runs: tuple[ModelRun, ...]
    unavailable: dict  # scattering -> reason
    wall_s: float
    profile: tuple = ()  # harness.render.hyperblend_profile.SettingEffect per settings mix

    def run(self, scattering: str, parameterisation: str) -> ModelRun | None:
        for r in self.runs:
            if r.scattering == scattering and r.parameterisation.name == parameterisation:
                return r
        return None

    @property
    def scattering_models(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(r.scattering for r in self.runs))

    @property
    def parameterisations(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(r.parameterisation.name for r in self.runs))

    def all_renders(self) -> tuple:
        return tuple(rec for r in self.runs for rec in r.renders)


def reproduce(config: ReproduceConfig = ReproduceConfig(), *, targets: TargetSet | None = None,
              model_factory: Callable[[str], object] | None = None,
              progress: Progress = NO_PROGRESS) -> Reproduction:
    """Fit the target set for each scattering model and parameterisation of ``config``.

    ``model_factory(scattering)`` builds the forward model (default: POV-Ray via
    :func:`harness.fit.inversion.make_model`); a scattering model it cannot build
    (``NotImplementedError``) is listed in ``unavailable`` instead of failing.
    ``progress`` counts each inversion's finished problems and the renders of a
    multiple-scattering table and its checks, each task labelled with its stage
    ("single/physical: fit 400 targets"); what each stage did and how long it
    took is logged (INFO) to this module's logger.
    """
    targets = targets if targets is not None else load_targets(config)
    start_all = time.perf_counter()
    factory = model_factory or (lambda s: forward_model(s, config, progress=StageProgress(progress, s)))
    runs, unavailable = [], {}
    L, W = targets.shape
    for scattering in config.scattering:
        try:
            base = factory(scattering)
        except NotImplementedError as err:
            unavailable[scattering] = str(err)
            _log.info(f"{scattering} scattering: not available ({err})")
            continue
        table_check = None
        if isinstance(base, TabulatedModel) and config.table_check_slabs > 0:
            table_check = base.check(held_out_slabs(config.table_check_slabs), cache=config.cache,
                                     workers=config.workers, scheduler=config.scheduler,
                                     progress=StageProgress(progress, f"{scattering}: table check"))
            _log.info(f"{scattering}: table against {config.table_check_slabs} held-out renders: max |dR| "
                      f"{table_check.max_error_leaf_range[0]:.2e}, |dT| {table_check.max_error_leaf_range[1]:.2e} "
                      "where R, T <= 1")
        for name in config.parameterisations:
            p = get_parameterisation(name)
            stage = StageProgress(progress, f"{scattering}/{p.name}")
            model = CountingModel(base)
            t0 = time.perf_counter()
            grid_spec = {k: np.asarray(v, dtype=float) for k, v in
                         (("depths", config.grid_depths), ("g", config.grid_g)) if v is not None}
            grid = RenderedGrid.build(p, model=model, **grid_spec)
            _log.info(f"{scattering}/{p.name}: grid of {len(grid.x)} renders, {time.perf_counter() - t0:.1f} s")
            a, ra, ta = starting_guess_targets()
            r_all, t_all = targets.reflectance.reshape(-1), targets.transmittance.reshape(-1)
            t1 = time.perf_counter()
            options = dict(model=model, tol=config.tol, max_iterations=config.max_iterations, progress=stage)
            if scattering == "single" and config.search == "closed-form":
                options["surrogate"] = closed_form_model
            if config.start == "grid":
                # the synthetic targets of Figure 3 ride in the same batches as the leaves
                both = invert(np.concatenate([ra, r_all]), np.concatenate([ta, t_all]), p, start=grid, **options)
                guess = polynomials_from_fit(p, a, both.take(slice(0, a.size)))
                fit = both.take(slice(a.size, None))
            else:
                guess = polynomials_from_fit(p, a, invert(ra, ta, p, start=grid, **options))
                _log.info(f"{scattering}/{p.name}: starting-guess polynomials, {time.perf_counter() - t0:.1f} s")
                fit = invert(r_all, t_all, p, start=guess, **options)
            t2 = time.perf_counter()
            calls, evaluations = model.calls, model.evaluations
            rr, rt = fit.rmse()
            _log.info(f"{scattering}/{p.name}: RMSE R {rr:.4f}, T {rt:.4f}; {t2 - t0:.1f} s "
                      f"({(t2 - t0) / L:.2f} s per leaf)")
            extra = {}
            if config.degeneracy_starts > 1:
                extra["degeneracy"] = degeneracy_experiment(p, model, fit, targets, starts=config.degeneracy_starts,
                                                            tol=config.tol, max_iterations=config.max_iterations,
                                                            progress=StageProgress(stage, "degeneracy"))
                _log.info(f"{scattering}/{p.name}: degeneracy experiment, {time.perf_counter() - t2:.1f} s")
            if config.surfaces:
                extra.update(_surfaces(config, p, model, grid, guess, f"{scattering}/{p.name}",
                                       StageProgress(stage, "surfaces"), table_model=_inverse_table_model(base, scattering)))
            if isinstance(base, TabulatedModel) and config.fit_check_points > 0:
                extra["table_seconds"] = base.render_seconds
                extra["fit_check"] = _render_fitted(base, fit, config, StageProgress(stage, "fitted points"))
                _log.info(f"{scattering}/{p.name}: {config.fit_check_points} fitted points rendered for real: max "
                          f"|dR| {extra['fit_check'].max_error[0]:.2e}, |dT| {extra['fit_check'].max_error[1]:.2e}")
            runs.append(ModelRun(scattering, p, grid, guess, fit, (L, W), t2 - t0, t2 - t1, calls, evaluations,
                                 tuple(model.renders) + tuple(getattr(base, "renders", ())),
                                 transport_renders=model.transport_renders, table_check=table_check, **extra))
        close = getattr(base, "close", None)
        if callable(close):
            close()
    profile = ()
    if config.profile_effects:
        profile = tuple(setting_effects(PROFILE_SLABS, quality=config.quality, cache=config.cache,
                                        workers=config.workers, scheduler=config.scheduler))
        _log.info(f"hyperblend scene profile: {len(profile)} settings mixes on {len(PROFILE_SLABS)} slabs")
    return Reproduction(config, targets, tuple(runs), unavailable, time.perf_counter() - start_all, profile)


class StageProgress:
    """A :class:`harness.progress.Progress` that labels each task with the stage it belongs to,
    ``"<stage>: <task>"``, and hands everything else to ``progress``."""

    def __init__(self, progress: Progress, stage: str):
        self._progress = progress
        self.stage = stage

    def start(self, total: int | None, label: str) -> None:
        self._progress.start(total, f"{self.stage}: {label}")

    def advance(self, n: int = 1) -> None:
        self._progress.advance(n)

    def close(self) -> None:
        self._progress.close()


def _render_fitted(table: TabulatedModel, fit: InversionResult, config: ReproduceConfig,
                   progress: Progress = NO_PROGRESS):
    """A seeded sample of converged fitted points, rendered for real and compared with the table."""
    converged = np.flatnonzero(fit.status == CONVERGED)
    pick = np.sort(np.random.default_rng(11).choice(converged, min(config.fit_check_points, converged.size),
                                                    replace=False))
    q = fit.physical[pick]
    return table.check(LeafParams(sigma_a=q[:, 0], sigma_s=q[:, 1], g=q[:, 2]), quality=config.quality,
                       cache=config.cache, workers=config.workers, scheduler=config.scheduler, progress=progress)


def forward_model(scattering: str, config: ReproduceConfig, *, progress: Progress = NO_PROGRESS):
    """The forward model of ``scattering`` for ``config``: POV-Ray renders per evaluation, or,
    for multiple scattering with ``multiple_model="table"``, a :class:`harness.render.tabulated.TabulatedModel`
    rendered once (its renders cached) and interpolated; ``progress`` counts that table's renders
    (a per-evaluation model counts nothing: its calls run inside an inversion, which counts)."""
    detector = config.detector if scattering == "multiple" else "nadir"
    if scattering == "multiple" and config.multiple_model == "table":
        start = time.perf_counter()
        model = build_tabulated_model(detector=detector, first_order_media=config.quality, cache=config.cache,
                                      workers=config.workers,
                                      scheduler=config.scheduler, progress=StageProgress(progress, "table"))
        _log.info(f"{scattering}: table of {model.reflectance.size} slabs from the orders of "
                  f"{model.axes.tau.size} x {model.axes.g.size} conservative slabs, {time.perf_counter() - start:.1f} s")
        return model
    return make_model(scattering, config.quality, cache=config.cache, workers=config.workers,
                      scheduler=config.scheduler, detector=detector)


@dataclass(frozen=True, eq=False)
class DegeneracyExperiment:
    """The same targets fitted from several random starts: how far apart the equivalent solutions lie."""

    parameterisation: Parameterisation
    wavelength_nm: np.ndarray  # (K,)
    fit: InversionResult  # K * starts problems, target-major
    starts: int

    def spread(self) -> dict[str, float]:
        """Median over targets of (max - min) across converged starts, per parameter, per q and for R, T."""
        k = self.wavelength_nm.size
        x = self.fit.x.reshape(k, self.starts, -1)
        q = self.fit.physical.reshape(k, self.starts, 3)
        ok = (self.fit.status == CONVERGED).reshape(k, self.starts)
        rt = np.stack([self.fit.reflectance, self.fit.transmittance], -1).reshape(k, self.starts, 2)
        out = {}
        usable = ok.sum(1) >= 2
        for label, values in ([(n, x[..., j]) for j, n in enumerate(self.parameterisation.names)]
                              + [(n, q[..., j]) for j, n in enumerate(("tau_a", "tau_s", "g"))]
                              + [("R", rt[..., 0]), ("T", rt[..., 1])]):
            v = np.where(ok, values, np.nan)
            ranges = np.nanmax(v, 1) - np.nanmin(v, 1)
            out[label] = float(np.median(ranges[usable])) if usable.any() else float("nan")
        out["targets"] = int(usable.sum())
        out["converged_fraction"] = float(ok.mean())
        return out


def degeneracy_experiment(p: Parameterisation, model, fit: InversionResult, targets: TargetSet, *, starts: int = 6,
                          count: int = 24, seed: int = 0, **invert_kwargs) -> DegeneracyExperiment | None:
    """Refit ``count`` converged (first-leaf) targets from ``starts`` random points of the search box (one batch)."""
    L, W = targets.shape
    first = np.flatnonzero(fit.status[:W] == CONVERGED)
    if first.size == 0:
        return None
    pick = first[np.linspace(0, first.size - 1, min(count, first.size)).round().astype(int)]
    rng = np.random.default_rng(seed)
    x0 = p.search_lower + (p.search_upper - p.search_lower) * rng.uniform(0.05, 0.95, (pick.size * starts, p.size))
    r = np.repeat(fit.target_reflectance[pick], starts)
    t = np.repeat(fit.target_transmittance[pick], starts)
    again = invert(r, t, p, model=model, start=x0, **invert_kwargs)
    return DegeneracyExperiment(p, targets.wavelength_nm[pick], again, starts)


def _inverse_table_model(base, scattering: str):
    """The cheap model an inverse table is built on: the closed form for single scattering (the same
    physics as POV-Ray's media within 3e-5 in R and 1.2e-4 in T at fitted points), the rendered table
    itself for multiple scattering; None where every evaluation is a render."""
    if scattering == "single":
        return closed_form_model
    return base if isinstance(base, TabulatedModel) else None


def _surfaces(config: ReproduceConfig, p, model, grid, guess, label, progress: Progress = NO_PROGRESS,
              table_model=None) -> dict:
    """Surface data (lattice fitted from the polynomials), functions, table, the inverse table built on
    ``table_model`` (none if None) and the comparison, scored on ``model``."""
    from harness.fit.inverse_table import InverseTable
    from harness.fit.surfaces import ParameterTable, compare_inversions, fit_surface_data, fit_surface_functions, held_out_targets

    t0 = time.perf_counter()
    data = fit_surface_data(p, model=model, grid=grid, start=guess, r_step=config.lattice_step[0],
                            t_step=config.lattice_step[1], tol=config.tol, max_iterations=config.max_iterations,
                            progress=StageProgress(progress, "lattice"))
    _log.info(f"{label}: surface data: {data.r.size} of {data.fit.x.shape[0]} lattice points fitted, "
              f"{time.perf_counter() - t0:.1f} s")
    if data.r.size < MIN_SURFACE_POINTS:
        _log.info(f"{label}: only {data.r.size} lattice points converged: no surfaces")
        return {"surface_data": None, "surfaces_wall_s": time.perf_counter() - t0}
    surface_model = fit_surface_functions(data)
    table = ParameterTable.from_surface_data(data)
    inverse_table = None
    if table_model is not None:
        inverse_table = InverseTable.build(p, model=table_model)
        _log.info(f"{label}: inverse table, {inverse_table.evaluations} evaluations, {inverse_table.build_s:.1f} s")
    comparison = None
    if config.comparison_targets > 0:
        r, t = held_out_targets(grid, table, config.comparison_targets)
        comparison = compare_inversions(r, t, p, model=model, grid=grid, surfaces=surface_model, table=table,
                                        inverse_table=inverse_table, tol=config.tol,
                                        max_iterations=config.max_iterations,
                                        progress=StageProgress(progress, "comparison"))
        _log.info(f"{label}: inversion comparison on {r.size} targets, {time.perf_counter() - t0:.1f} s")
    return {"surface_data": data, "surface_model": surface_model, "table": table, "comparison": comparison,
            "inverse_table": inverse_table, "surfaces_wall_s": time.perf_counter() - t0}
