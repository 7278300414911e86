"""Reproduce HyperBlend's per-wavelength fit (Riihiaho et al. 2022, section 2.2 and Figures 3-6).

:func:`reproduce` fits every wavelength of every leaf of a target set, for each
scattering model and parameterisation asked for, and returns a
:class:`Reproduction`: values only.  :func:`figures`, :func:`tables` and
:func:`summary` turn it into matplotlib figures, CSV rows and markdown; only the
command line (``python -m harness reproduce``) writes them into ``results/``.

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
:class:`harness.render.tabulated.TabulatedModel` of 630 rendered slabs (about 20 minutes
once, then cached), checked against held-out renders and against fitted points
rendered for real; ``multiple_model="render"`` renders every evaluation.
HyperBlend's own scene settings are rendered one by one on a few slabs
(:mod:`harness.render.hyperblend_profile`).

Targets: the ANGERS leaves (:func:`harness.io.spectra.read_angers`) when a folder is
given or found, else the embedded PROSPECT-D set
(:mod:`harness.io.prospect_targets`), which needs nothing outside the repository.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from harness.model.hyperblend import Parameterisation, parameterisation as get_parameterisation
from harness.fit.inversion import (
    CONVERGED,
    CountingModel,
    InversionResult,
    RenderedGrid,
    StartingGuess,
    invert,
    make_model,
    polynomials_from_fit,
    starting_guess_targets,
)
from harness.model.params import LeafParams
from harness.scene.batch import MediaQuality
from harness.io.spectra import Spectra, read_angers
from harness.render.hyperblend_profile import PROFILE_SLABS, effect_rows as profile_effect_rows, setting_effects
from harness.render.tabulated import TabulatedModel, held_out_slabs

#: The paper's numbers (Riihiaho et al. 2022): 28 birch leaves, 400-2300 nm at 5 nm.
PAPER = {
    "rmse_r": 0.0010,
    "rmse_t": 0.0008,
    "minutes_per_leaf": 70.0,
    "machine": "4-core Intel i7-7700K, Blender Cycles",
    "evaluations_per_wavelength": 40,
    "leaves": 28,
    "range_nm": (400, 2300),
    "step_nm": 5,
}


#: Fewest converged lattice points that make parameter surfaces.
MIN_SURFACE_POINTS = 12


def default_angers_dir() -> Path:
    """``$ANGERS_DIR``, else ``../shared/data/angers`` beside the checkout."""
    if "ANGERS_DIR" in os.environ:
        return Path(os.environ["ANGERS_DIR"])
    return Path(__file__).resolve().parents[3] / "shared" / "data" / "angers"


@dataclass(frozen=True)
class ReproduceConfig:
    """What to reproduce.  ``targets``: "auto" (ANGERS if found, else PROSPECT-D), "angers" or "prospect"."""

    targets: str = "auto"
    angers_dir: Path | None = None
    leaves: int = 28
    step_nm: float = 5.0
    wavelength_min: float = 400.0
    wavelength_max: float = 2300.0
    scattering: tuple[str, ...] = ("single",)  # add "multiple" explicitly: ~1-3 s per evaluation on 2 cores
    parameterisations: tuple[str, ...] = ("hyperblend", "physical")
    start: str = "grid"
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
        if self.targets not in ("auto", "angers", "prospect"):
            raise ValueError(f"targets must be auto, angers or prospect, got {self.targets!r}")
        if self.multiple_model not in ("table", "render"):
            raise ValueError(f"multiple_model must be table or render, got {self.multiple_model!r}")
        if self.start not in ("grid", "polynomial"):
            raise ValueError(f"start must be grid or polynomial, got {self.start!r}")
        if self.leaves < 1 or self.step_nm <= 0 or self.wavelength_max < self.wavelength_min:
            raise ValueError("need leaves >= 1, step_nm > 0 and wavelength_max >= wavelength_min")
        for p in self.parameterisations:
            get_parameterisation(p)


@dataclass(frozen=True, eq=False)
class TargetSet:
    """L leaves' R and T on W common wavelengths."""

    description: str
    source: str  # "angers" or "prospect"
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
    if use_angers:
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
        raise ValueError(f"{spectra.sample_id}: wavelengths {wavelengths.min():g}-{wavelengths.max():g} nm "
                         f"outside the data's {wl.min():g}-{wl.max():g} nm")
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
        return np.sqrt(np.nanmean(er**2, axis=1)), np.sqrt(np.nanmean(et**2, axis=1))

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
              progress: Callable[[str], None] | None = None) -> Reproduction:
    """Fit the target set for each scattering model and parameterisation of ``config``.

    ``model_factory(scattering)`` builds the forward model (default: POV-Ray via
    :func:`harness.fit.inversion.make_model`); a scattering model it cannot build
    (``NotImplementedError``) is listed in ``unavailable`` instead of failing.
    """
    say = progress or (lambda message: None)
    targets = targets if targets is not None else load_targets(config)
    start_all = time.perf_counter()
    factory = model_factory or (lambda s: forward_model(s, config, progress=say))
    runs, unavailable = [], {}
    L, W = targets.shape
    for scattering in config.scattering:
        try:
            base = factory(scattering)
        except NotImplementedError as err:
            unavailable[scattering] = str(err)
            say(f"{scattering} scattering: not available ({err})")
            continue
        table_check = None
        if isinstance(base, TabulatedModel) and config.table_check_slabs > 0:
            table_check = base.check(held_out_slabs(config.table_check_slabs), cache=config.cache,
                                     workers=config.workers, scheduler=config.scheduler)
            say(f"{scattering}: table against {config.table_check_slabs} held-out renders: max |dR| "
                f"{table_check.max_error_leaf_range[0]:.2e}, |dT| {table_check.max_error_leaf_range[1]:.2e} "
                "where R, T <= 1")
        for name in config.parameterisations:
            p = get_parameterisation(name)
            model = CountingModel(base)
            t0 = time.perf_counter()
            grid_spec = {k: np.asarray(v, dtype=float) for k, v in
                         (("depths", config.grid_depths), ("g", config.grid_g)) if v is not None}
            grid = RenderedGrid.build(p, model=model, **grid_spec)
            say(f"{scattering}/{p.name}: grid of {len(grid.x)} renders, {time.perf_counter() - t0:.1f} s")
            a, ra, ta = starting_guess_targets()
            r_all, t_all = targets.reflectance.reshape(-1), targets.transmittance.reshape(-1)
            t1 = time.perf_counter()

            def tick(iteration, active, evaluations, _label=f"{scattering}/{p.name}"):
                say(f"{_label}: iteration {iteration}: {active} problems, {evaluations} evaluations, "
                    f"{time.perf_counter() - t1:.1f} s")

            options = dict(model=model, tol=config.tol, max_iterations=config.max_iterations, progress=tick)
            if config.start == "grid":
                # the synthetic targets of Figure 3 ride in the same batches as the leaves
                both = invert(np.concatenate([ra, r_all]), np.concatenate([ta, t_all]), p, start=grid, **options)
                guess = polynomials_from_fit(p, a, both.take(slice(0, a.size)))
                fit = both.take(slice(a.size, None))
            else:
                guess = polynomials_from_fit(p, a, invert(ra, ta, p, start=grid, **options))
                say(f"{scattering}/{p.name}: starting-guess polynomials, {time.perf_counter() - t0:.1f} s")
                fit = invert(r_all, t_all, p, start=guess, **options)
            t2 = time.perf_counter()
            calls, evaluations = model.calls, model.evaluations
            rr, rt = fit.rmse()
            say(f"{scattering}/{p.name}: RMSE R {rr:.4f}, T {rt:.4f}; {t2 - t0:.1f} s ({(t2 - t0) / L:.2f} s per leaf)")
            extra = {}
            if config.degeneracy_starts > 1:
                extra["degeneracy"] = degeneracy_experiment(p, model, fit, targets, starts=config.degeneracy_starts,
                                                            tol=config.tol, max_iterations=config.max_iterations)
                say(f"{scattering}/{p.name}: degeneracy experiment, {time.perf_counter() - t2:.1f} s")
            if config.surfaces:
                extra.update(_surfaces(config, p, model, grid, guess, say, f"{scattering}/{p.name}"))
            if isinstance(base, TabulatedModel) and config.fit_check_points > 0:
                extra["table_seconds"] = base.render_seconds
                extra["fit_check"] = _render_fitted(base, fit, config)
                say(f"{scattering}/{p.name}: {config.fit_check_points} fitted points rendered for real: max "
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
        say(f"hyperblend scene profile: {len(profile)} settings mixes on {len(PROFILE_SLABS)} slabs")
    return Reproduction(config, targets, tuple(runs), unavailable, time.perf_counter() - start_all, profile)


def _render_fitted(table: TabulatedModel, fit: InversionResult, config: ReproduceConfig):
    """A seeded sample of converged fitted points, rendered for real and compared with the table."""
    converged = np.flatnonzero(fit.status == CONVERGED)
    pick = np.sort(np.random.default_rng(11).choice(converged, min(config.fit_check_points, converged.size),
                                                    replace=False))
    q = fit.physical[pick]
    return table.check(LeafParams(sigma_a=q[:, 0], sigma_s=q[:, 1], g=q[:, 2]), quality=config.quality,
                       cache=config.cache, workers=config.workers, scheduler=config.scheduler)


def forward_model(scattering: str, config: ReproduceConfig, progress: Callable[[str], None] | None = None):
    """The forward model of ``scattering`` for ``config``: POV-Ray renders per evaluation, or,
    for multiple scattering with ``multiple_model="table"``, a :class:`harness.render.tabulated.TabulatedModel`
    rendered once (its renders cached) and interpolated."""
    detector = config.detector if scattering == "multiple" else "nadir"
    if scattering == "multiple" and config.multiple_model == "table":
        start = time.perf_counter()
        model = TabulatedModel.build(scattering, detector, quality=config.quality, cache=config.cache,
                                     workers=config.workers, scheduler=config.scheduler)
        if progress is not None:
            progress(f"{scattering}: table of {model.reflectance.size} rendered slabs, "
                     f"{time.perf_counter() - start:.1f} s")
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


def _surfaces(config: ReproduceConfig, p, model, grid, guess, say, label) -> dict:
    """Surface data (lattice fitted from the polynomials), functions, table and the comparison."""
    from harness.fit.surfaces import ParameterTable, compare_inversions, fit_surface_data, fit_surface_functions, held_out_targets

    t0 = time.perf_counter()
    data = fit_surface_data(p, model=model, grid=grid, start=guess, r_step=config.lattice_step[0],
                            t_step=config.lattice_step[1], tol=config.tol, max_iterations=config.max_iterations)
    say(f"{label}: surface data: {data.r.size} of {data.fit.x.shape[0]} lattice points fitted, "
        f"{time.perf_counter() - t0:.1f} s")
    if data.r.size < MIN_SURFACE_POINTS:
        say(f"{label}: only {data.r.size} lattice points converged: no surfaces")
        return {"surface_data": None, "surfaces_wall_s": time.perf_counter() - t0}
    surface_model = fit_surface_functions(data)
    table = ParameterTable.from_surface_data(data)
    comparison = None
    if config.comparison_targets > 0:
        r, t = held_out_targets(grid, table, config.comparison_targets)
        comparison = compare_inversions(r, t, p, model=model, grid=grid, surfaces=surface_model, table=table,
                                        tol=config.tol, max_iterations=config.max_iterations)
        say(f"{label}: inversion comparison on {r.size} targets, {time.perf_counter() - t0:.1f} s")
    return {"surface_data": data, "surface_model": surface_model, "table": table, "comparison": comparison,
            "surfaces_wall_s": time.perf_counter() - t0}


# --------------------------------------------------------------------------- tables


def rmse_rows(rep: Reproduction) -> tuple[list[str], list[list]]:
    """The RMSE and cost table, one row per run."""
    header = ["scattering", "parameterisation", "leaves", "wavelengths", "rmse_r", "rmse_t", "leaf_rmse_r_mean",
              "leaf_rmse_t_mean", "leaf_rmse_r_std", "leaf_rmse_t_std", "converged_fraction", "wall_s",
              "wall_s_per_leaf", "fit_wall_s", "forward_calls", "evaluations", "evaluations_per_wavelength",
              "fit_evaluations_per_wavelength", "renders", "renders_per_iteration"]
    rows = []
    L, W = rep.targets.shape
    for run in rep.runs:
        rr, rt = run.fit.rmse()
        lr, lt = run.leaf_rmse()
        valid = run.fit.status != "skipped"
        rows.append([
            run.scattering, run.parameterisation.name, L, W, rr, rt, np.nanmean(lr), np.nanmean(lt), np.nanstd(lr),
            np.nanstd(lt), float((run.fit.status[valid] == CONVERGED).mean()), run.wall_s, run.wall_s / L,
            run.fit_wall_s, run.forward_calls, run.evaluations, run.evaluations / max(1, valid.sum()),
            float(run.fit.evaluations[valid].mean()), len(run.renders) + run.transport_renders,
            (len(run.renders) + run.transport_renders) / max(1, run.forward_calls),
        ])
    return header, rows


def fit_rows(run: ModelRun, targets: TargetSet) -> tuple[list[str], list[list]]:
    """Per leaf and wavelength: measured and simulated R, T, status and parameters."""
    p = run.parameterisation
    header = ["leaf", "wavelength_nm", "r_target", "t_target", "r_sim", "t_sim", "status", "iterations",
              "evaluations", *p.names, "tau_a", "tau_s", "g"]
    fit = run.fit
    q = fit.physical
    L, W = run.shape
    rows = []
    for k in range(L * W):
        leaf, w = divmod(k, W)
        rows.append([targets.ids[leaf], targets.wavelength_nm[w], fit.target_reflectance[k],
                     fit.target_transmittance[k], fit.reflectance[k], fit.transmittance[k], fit.status[k],
                     fit.iterations[k], fit.evaluations[k], *fit.x[k], *q[k]])
    return header, rows


def starting_guess_rows(rep: Reproduction) -> tuple[list[str], list[list]]:
    """Polynomial coefficients (highest power first) per run and parameter."""
    degree = max(r.starting_guess.coefficients.shape[1] for r in rep.runs) - 1 if rep.runs else 0
    header = ["scattering", "parameterisation", "parameter", *[f"c{degree - i}" for i in range(degree + 1)]]
    rows = []
    for run in rep.runs:
        for name, c in zip(run.parameterisation.names, run.starting_guess.coefficients):
            rows.append([run.scattering, run.parameterisation.name, name, *c])
    return header, rows


def leaf_rmse_rows(rep: Reproduction) -> tuple[list[str], list[list]]:
    header = ["scattering", "parameterisation", "leaf", "rmse_r", "rmse_t"]
    rows = []
    for run in rep.runs:
        lr, lt = run.leaf_rmse()
        rows += [[run.scattering, run.parameterisation.name, leaf, a, b] for leaf, a, b in zip(rep.targets.ids, lr, lt)]
    return header, rows


def tables(rep: Reproduction) -> dict[str, tuple[list[str], list[list]]]:
    """CSV name -> (header, rows)."""
    out = {"rmse.csv": rmse_rows(rep), "leaf_rmse.csv": leaf_rmse_rows(rep), "starting_guess.csv": starting_guess_rows(rep)}
    for run in rep.runs:
        out[f"fits_{run.scattering}_{run.parameterisation.name}.csv"] = fit_rows(run, rep.targets)
    if any(run.degeneracy is not None for run in rep.runs):
        out["degeneracy.csv"] = degeneracy_rows(rep)
    if any(run.table_check is not None for run in rep.runs):
        out["table_check.csv"] = table_check_rows(rep)
    if rep.profile:
        out["profile_effects.csv"] = profile_effect_rows(PROFILE_SLABS, list(rep.profile))
    if any(run.surface_data is not None for run in rep.runs):
        out["surface_functions.csv"] = surface_function_rows(rep)
        if any(run.comparison is not None for run in rep.runs):
            out["inversion_comparison.csv"] = comparison_rows(rep)
        for run in rep.runs:
            if run.surface_data is not None:
                d = run.surface_data
                out[f"surface_points_{run.scattering}_{run.parameterisation.name}.csv"] = (
                    ["r", "t", *d.names], [[a, b, *x] for a, b, x in zip(d.r, d.t, d.x)])
    return out


def cache_sentence(rep: Reproduction) -> str:
    """How many of the run's renders came from the render cache: wall times mean rendering only when none did."""
    records = [r for r in rep.all_renders() if hasattr(r, "cached")]
    cached = sum(r.cached for r in records)
    if not records:
        return "No render records (the forward model rendered nothing itself)."
    if cached == 0:
        return f"All {len(records)} batch renders were rendered in this run (none from the render cache)."
    return (f"{cached} of {len(records)} batch renders came from the render cache, so these wall times are not "
            "rendering times (`python benchmarks/inversion_speed.py` times renders from an empty cache).")


def profile_lines(profile) -> list[str]:
    """Markdown: how much each HyperBlend scene setting changes R and T (``profile_effects.csv``)."""
    lines = ["", "## HyperBlend's scene as a POV-Ray profile", "",
             f"`povscenes/hyperblend/profile.pov` (`harness.render.hyperblend_profile`): the same leaf under HyperBlend's "
             f"settings one at a time, single scattering, {len(PROFILE_SLABS)} leaf-like slabs "
             "(`PROFILE_SLABS`; per slab in `profile_effects.csv`).  Change against the clean physical profile "
             "(nadir rays, point sun, no world light, ideal whites):", "",
             "| settings | median dR / R | range | median dT / T | range |", "|---|---|---|---|---|"]
    for e in profile[1:]:
        rr, rt = e.relative_r, e.relative_t
        lines.append(f"| {e.label} | {np.nanmedian(rr):+.1%} | {np.nanmin(rr):+.1%} to {np.nanmax(rr):+.1%} | "
                     f"{np.nanmedian(rt):+.1%} | {np.nanmin(rt):+.1%} to {np.nanmax(rt):+.1%} |")
    lines += ["", "What differs from Blender: the world is a dome of 48 parallel lights and the sun a disc of 19 "
              "(POV-Ray media see light sources only, never a background or radiosity); the Oren-Nayar white is a "
              "Lambertian of albedo 0.78; media scatter once; each image is 8 x 8 rays.  The world radiance is "
              "Blender's default grey per unit sun strength, which assumes HyperBlend's sun of strength 1."]
    return lines


def table_check_rows(rep: Reproduction) -> tuple[list[str], list[list]]:
    """Held-out slabs of each rendered table: rendered against interpolated (R, T)."""
    header = ["scattering", "tau", "albedo", "g", "rendered_r", "table_r", "rendered_t", "table_t"]
    rows, seen = [], set()
    for run in rep.runs:
        check = run.table_check
        if check is None or run.scattering in seen:
            continue
        seen.add(run.scattering)
        p = check.params
        for k in range(len(p)):
            rows.append([run.scattering, p.optical_thickness[k], p.albedo[k], p.g[k], check.rendered_r[k],
                         check.interpolated_r[k], check.rendered_t[k], check.interpolated_t[k]])
    return header, rows


def degeneracy_rows(rep: Reproduction) -> tuple[list[str], list[list]]:
    """Median spread across random starts, per run and quantity."""
    header = ["scattering", "parameterisation", "quantity", "median_range_across_starts", "targets", "starts",
              "converged_fraction"]
    rows = []
    for run in rep.runs:
        if run.degeneracy is None:
            continue
        spread = run.degeneracy.spread()
        for key, value in spread.items():
            if key in ("targets", "converged_fraction"):
                continue
            rows.append([run.scattering, run.parameterisation.name, key, value, spread["targets"],
                         run.degeneracy.starts, spread["converged_fraction"]])
    return header, rows


def surface_function_rows(rep: Reproduction) -> tuple[list[str], list[list]]:
    header = ["scattering", "parameterisation", "parameter", "form", "a", "b", "c", "d", "rmse_on_points", "points"]
    rows = []
    for run in rep.runs:
        if run.surface_model is None:
            continue
        for f in run.surface_model.functions:
            rows.append([run.scattering, run.parameterisation.name, f.parameter, f.form, *f.coefficients, f.rmse,
                         run.surface_data.r.size])
    return header, rows


def comparison_rows(rep: Reproduction) -> tuple[list[str], list[list]]:
    header = ["scattering", "parameterisation", "method", "targets", "rmse_r", "rmse_t", "max_error", "within_tol",
              "predict_s", "total_s", "evaluations", "forward_calls", "speedup_vs_optimisation", "error_ratio_vs_optimisation"]
    rows = []
    for run in rep.runs:
        if run.comparison is None:
            continue
        base = run.comparison.score("optimisation (grid start)")
        base_error = max(np.hypot(base.rmse_r, base.rmse_t), 1e-12)
        for sc in run.comparison.scores:
            rows.append([run.scattering, run.parameterisation.name, sc.method, sc.targets, sc.rmse_r, sc.rmse_t,
                         sc.max_error, sc.within_tol, sc.predict_s, sc.total_s, sc.evaluations, sc.forward_calls,
                         base.total_s / max(sc.total_s, 1e-12), np.hypot(sc.rmse_r, sc.rmse_t) / base_error])
    return header, rows


def write_surface_figures(rep: Reproduction, folder: Path, window_size=(1024, 768)) -> list[str]:
    """pyvista PNG and HTML of every parameter surface into ``folder`` (the caller's run folder); the names."""
    from harness.fit.surfaces import plot_surface

    names = []
    for run in rep.runs:
        if run.surface_model is None:
            continue
        for f in run.surface_model.functions:
            stem = f"surface_{run.scattering}_{run.parameterisation.name}_{f.parameter}"
            plot_surface(run.surface_data, f, Path(folder) / f"{stem}.png", html_path=Path(folder) / f"{stem}.html",
                         window_size=window_size, table=run.table,
                         title=f"{run.scattering} scattering: {f.formula}")
            names += [f"{stem}.png", f"{stem}.html"]
    return names


# --------------------------------------------------------------------------- figures


def figures(rep: Reproduction) -> dict[str, object]:
    """PNG name -> matplotlib Figure: Figures 3-6 per parameterisation, scattering models side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    models = rep.scattering_models
    wl = rep.targets.wavelength_nm
    for name in rep.parameterisations:
        runs = [rep.run(s, name) for s in models]
        p = runs[0].parameterisation
        # Figure 3: starting-guess polynomials
        fig, axes = plt.subplots(1, p.size, figsize=(3.2 * p.size, 3.2), constrained_layout=True, squeeze=False)
        a_line = np.linspace(0, 1, 201)
        for run, colour in zip(runs, ("C0", "C3", "C2")):
            guess = run.starting_guess
            for j, ax in enumerate(axes[0]):
                ok = guess.sample_fit.status == CONVERGED
                ax.plot(guess.absorption[ok], guess.samples[ok, j], "o", color=colour, ms=4, label=f"{run.scattering}: fitted")
                ax.plot(guess.absorption[~ok], guess.samples[~ok, j], "x", color=colour, ms=4,
                        label=f"{run.scattering}: out of reach (closest)")
                ax.plot(a_line, np.polyval(guess.coefficients[j], a_line), "-", color=colour, lw=1.2,
                        label=f"{run.scattering}: polynomial")
        for j, ax in enumerate(axes[0]):
            ax.set_xlabel("absorption a = 1 - (r + t)")
            ax.set_title(p.names[j])
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"Starting guess (Figure 3): targets r = t = (1 - a)/2, {p.name} parameters")
        out[f"fig3_starting_guess_{name}.png"] = fig

        # Figure 4: mean and std of measured and simulated R and T
        fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), 4), constrained_layout=True, squeeze=False,
                                 sharey=True)
        for run, ax in zip(runs, axes[0]):
            for meas, sim, label, colour in ((rep.targets.reflectance, run.sim_r, "R", "C0"),
                                             (rep.targets.transmittance, run.sim_t, "T", "C3")):
                m, s = np.nanmean(meas, 0), np.nanstd(meas, 0)
                ax.plot(wl, m, color=colour, lw=1.2, label=f"{label} measured mean")
                ax.fill_between(wl, m - s, m + s, color=colour, alpha=0.2, lw=0)
                m2, s2 = np.nanmean(sim, 0), np.nanstd(sim, 0)
                ax.plot(wl, m2, "--", color="k" if label == "R" else "0.4", lw=1.0, label=f"{label} simulated mean")
                ax.plot(wl, m2 - s2, ":", color="k" if label == "R" else "0.4", lw=0.7)
                ax.plot(wl, m2 + s2, ":", color="k" if label == "R" else "0.4", lw=0.7)
            ax.set_title(run.label)
            ax.set_xlabel("wavelength (nm)")
        axes[0, 0].set_ylabel("reflectance / transmittance factor")
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"Measured and simulated R, T: mean and std over {rep.targets.shape[0]} leaves (Figure 4)")
        out[f"fig4_mean_std_{name}.png"] = fig

        # Figure 5: wavelength-wise errors
        fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), 3.6), constrained_layout=True, squeeze=False,
                                 sharey=True)
        for run, ax in zip(runs, axes[0]):
            for err, label, colour in ((run.per_leaf(run.fit.error_r), "R", "C0"),
                                       (run.per_leaf(run.fit.error_t), "T", "C3")):
                e = np.abs(err)
                m, s = np.nanmean(e, 0), np.nanstd(e, 0)
                ax.plot(wl, m, color=colour, lw=1.0, label=f"|{label}sim - {label}meas| mean")
                ax.fill_between(wl, np.maximum(m - s, 1e-7), m + s, color=colour, alpha=0.2, lw=0)
            ax.axhline(rep.config.tol, color="k", ls=":", lw=0.8, label=f"tolerance {rep.config.tol:g}")
            ax.set_yscale("log")
            ax.set_ylim(1e-6, 1)
            ax.set_title(run.label)
            ax.set_xlabel("wavelength (nm)")
        axes[0, 0].set_ylabel("absolute error")
        axes[0, 0].legend(fontsize=7)
        fig.suptitle("Wavelength-wise error, mean and std over leaves (Figure 5)")
        out[f"fig5_errors_{name}.png"] = fig

        # Figure 6: parameter spectra
        fig, axes = plt.subplots(p.size, len(runs), figsize=(6 * len(runs), 2.2 * p.size), constrained_layout=True,
                                 squeeze=False, sharex=True)
        for c, run in enumerate(runs):
            x = run.per_leaf(run.fit.x)
            for j in range(p.size):
                ax = axes[j, c]
                m, s = np.nanmean(x[..., j], 0), np.nanstd(x[..., j], 0)
                ax.plot(wl, m, color="C2", lw=1.0)
                ax.fill_between(wl, m - s, m + s, color="C2", alpha=0.25, lw=0)
                ax.set_ylabel(p.names[j])
                if j == 0:
                    ax.set_title(run.label)
            axes[-1, c].set_xlabel("wavelength (nm)")
        fig.suptitle("Fitted parameter spectra, mean and std over leaves (Figure 6)")
        out[f"fig6_parameters_{name}.png"] = fig
    return out


# --------------------------------------------------------------------------- summary


def summary(rep: Reproduction, outputs: list[str] | None = None) -> str:
    """Markdown summary: targets, RMSE table against the paper, cost, degeneracy, what is missing."""
    cfg = rep.config
    L, W = rep.targets.shape
    header, rows = rmse_rows(rep)
    col = {h: i for i, h in enumerate(header)}
    lines = [
        "# Per-wavelength fit (HyperBlend section 2.2) reproduced with POV-Ray",
        "",
        f"Targets: {rep.targets.description}; {W} wavelengths, {rep.targets.wavelength_nm[0]:g}-"
        f"{rep.targets.wavelength_nm[-1]:g} nm at {cfg.step_nm:g} nm.  Start: {cfg.start} "
        f"({'nearest of a grid of real renders' if cfg.start == 'grid' else 'polynomials in absorption, as in the paper'}); "
        f"tolerance max(|dR|, |dT|) <= {cfg.tol:g}; at most {cfg.max_iterations} iterations.  Detector: nadir "
        f"(HyperBlend's cameras){'' if cfg.detector == 'nadir' else f'; multiple scattering: {cfg.detector}'}.",
        "",
        "| scattering | parameters | RMSE R | RMSE T | converged | wall s / leaf | evaluations / wavelength | forward calls | renders / iteration |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| paper (Blender, {PAPER['leaves']} birch leaves) | hyperblend | {PAPER['rmse_r']:.4f} | {PAPER['rmse_t']:.4f} | | "
        f"~{PAPER['minutes_per_leaf'] * 60:.0f} ({PAPER['machine']}) | ~{PAPER['evaluations_per_wavelength']} | one per evaluation | 1 |",
    ]
    for row in rows:
        lines.append(
            f"| {row[col['scattering']]} | {row[col['parameterisation']]} | {row[col['rmse_r']]:.4f} | "
            f"{row[col['rmse_t']]:.4f} | {row[col['converged_fraction']]:.1%} | {row[col['wall_s_per_leaf']]:.2f} | "
            f"{row[col['evaluations_per_wavelength']]:.1f} | {row[col['forward_calls']]} | "
            f"{row[col['renders_per_iteration']]:.1f} |"
        )
    for scattering, reason in rep.unavailable.items():
        lines.append(f"| {scattering} | - | not available | | | | | | |")
    lines += [
        "",
        "RMSE is over all leaves and wavelengths.  Evaluations per wavelength count everything spent on the leaf set "
        "(grid and starting-guess fits included); all wavelengths of all leaves share each forward call, so the "
        "wall time per leaf is the run's wall time divided by the number of leaves.  "
        + cache_sentence(rep),
        "",
    ]
    for run in rep.runs:
        fit = run.fit
        counts = fit.counts()
        valid = fit.status != "skipped"
        out_of_reach = valid & (fit.status != CONVERGED)
        lines.append(
            f"* **{run.label}**: {counts['converged']} of {int(valid.sum())} (leaf, wavelength) targets within "
            f"tolerance, {counts['stationary']} stationary and {counts['max-iterations']} at the iteration limit "
            f"(the closest point found; median (R, T) distance there "
            f"{np.nanmedian(fit.distance[out_of_reach]) if out_of_reach.any() else 0:.3g}), {counts['skipped']} "
            f"skipped (no measurement)."
        )
    for run in rep.runs:
        if run.fit_check is None:
            continue
        c = run.fit_check
        lines += ["", f"**{run.label}, fitted points rendered for real**: {c.params.sigma_a.size} converged "
                  f"(leaf, wavelength) fits, rendered with POV-Ray's successive orders, against the table the fit "
                  f"used: RMSE {c.rms_error[0]:.4f} in R, {c.rms_error[1]:.4f} in T (max {c.max_error[0]:.4f}, "
                  f"{c.max_error[1]:.4f}).  The table ({run.table_seconds:.0f} s to build here, shared by all "
                  "leaves and both parameterisations; about 20 min on 2 cores from an empty render cache) is not in "
                  "the wall time per leaf above."]
    checked = {run.scattering: run.table_check for run in rep.runs if run.table_check is not None}
    for scattering, check in checked.items():
        leaf_r, leaf_t = check.max_error_leaf_range
        rel_r, rel_t = check.max_relative_error
        lines += ["", f"**{scattering.capitalize()} scattering from a rendered table** (`harness.render.tabulated`): "
                  f"{check.params.sigma_a.size} held-out slabs (random in ln tau, sqrt(1 - albedo), g), rendered "
                  f"for real, differ from the interpolated table by at most {leaf_r:.4f} in R and {leaf_t:.4f} in T "
                  f"where R, T <= 1 (all slabs: {check.max_error[0]:.4f}, {check.max_error[1]:.4f}, relative "
                  f"{rel_r:.2%}, {rel_t:.2%}; `table_check.csv`).  The fit's RMSE is against the table; a fitted "
                  "point's rendered (R, T) differs from it by up to the table's error."]
    if rep.unavailable:
        lines += ["", "Not run:"] + [f"* {s} scattering: {reason}" for s, reason in rep.unavailable.items()]
    if rep.profile:
        lines += profile_lines(rep.profile)
    lines += [
        "",
        "## What single scattering can reach",
        "",
        "POV-Ray media scatter once.  With g >= 0 (HyperBlend's range) a slab's nadir reflectance factor is at most "
        "0.125 and min(R, T) at most about 0.10, so green-peak and near-infrared targets (R, T ~ 0.45) are out of "
        "reach: the fit returns the closest reachable point and the residual above says how far it is.  "
        "HyperBlend's box also caps the total optical depth: tau_a + tau_s = 6 (mf ad + (1 - mf) sd) <= 6, so very "
        "dark targets (R ~ 0.04 with T < 0.001, blue and red bands) need more depth than HyperBlend's parameters "
        "give; the physical box (each depth up to 6) reaches them.",
        "",
        "## Four parameters onto three",
        "",
        "The renderer sees only q = (tau_a, tau_s, g) = (6 mf ad, 6 (1 - mf) sd, clip(2 ai - 1, 0, 0.99)).  "
        "(ad, sd, mf) -> (tau_a, tau_s) has rank 2 with null direction (-ad (1-mf), mf sd, mf (1-mf)): every leaf "
        "is a curve of HyperBlend points, and ai <= 0.5 all give g = 0.  Two measured numbers against three "
        "physical ones leave one more free direction.  The batched Levenberg-Marquardt takes minimum-norm steps "
        "(nothing along null directions to first order) and a weak prior (weight 1e-3) toward the start picks the "
        "nearest point of the solution set, so the start decides which equivalent parameters appear in Figure 6.",
    ]
    for run in rep.runs:
        if run.degeneracy is None:
            continue
        sp = run.degeneracy.spread()
        names = run.parameterisation.names
        lines += [
            "",
            f"Measured ({run.label}): {sp['targets']} converged first-leaf targets refitted from "
            f"{run.degeneracy.starts} random starts each ({sp['converged_fraction']:.0%} of the refits converged).  "
            "Median range across starts: " + ", ".join(f"{n} {sp[n]:.3g}" for n in names)
            + f"; tau_a {sp['tau_a']:.3g}, tau_s {sp['tau_s']:.3g}, g {sp['g']:.3g}; R {sp['R']:.2g}, T {sp['T']:.2g} "
            "(`degeneracy.csv`).  Equal R and T, different parameters: which one is reported depends on the start.",
        ]
    if any(run.comparison is not None for run in rep.runs):
        header, rows = comparison_rows(rep)
        c = {h: i for i, h in enumerate(header)}
        lines += [
            "",
            "## Parameter surfaces and fast inversion (HyperBlend 0.2)",
            "",
            f"Evenly spaced (r, t) (steps {cfg.lattice_step[0]:g}, {cfg.lattice_step[1]:g}, r + t <= 1, near what the "
            "grid of renders reached) were fitted from the starting-guess polynomials; the converged ones are the "
            "surface data (`surface_points_*.csv`, `surface_*.png` / `.html`).  Surface functions "
            "(`surface_functions.csv`) and a linear lookup table on their triangulation were built from them and "
            f"compared on {cfg.comparison_targets} reachable targets inside the table's hull.  'Total s' includes the "
            "render that turns the predicted parameters into R and T (one batch for the fast methods).",
            "",
            "| scattering | parameters | method | RMSE R | RMSE T | within tol | total s | forward calls | speed-up | error ratio |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for row in rows:
            lines.append(
                f"| {row[c['scattering']]} | {row[c['parameterisation']]} | {row[c['method']]} | {row[c['rmse_r']]:.4f} | "
                f"{row[c['rmse_t']]:.4f} | {row[c['within_tol']]:.0%} | {row[c['total_s']]:.2f} | "
                f"{row[c['forward_calls']]} | {row[c['speedup_vs_optimisation']]:.0f}x | "
                f"{row[c['error_ratio_vs_optimisation']]:.1f} |")
        lines += [
            "",
            "HyperBlend 0.2 reports its fast methods about 200x faster with 2-4x the error.  The surface functions were "
            "designed for Blender's multiple scattering; fitted to the single-scattering surfaces they are a poor "
            "description (see `rmse_on_points`), and interpolation (the table) between neighbouring fits is only as "
            "good as their agreement on one branch of the degenerate solution set.",
        ]
    if outputs:
        lines += ["", "## Files", ""] + [f"* `{name}`" for name in outputs]
    return "\n".join(lines) + "\n"
