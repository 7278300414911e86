"""Leave-species-out cross-validation of the slab's calibrated coefficients, beside PROSPECT-D.

For each fold of :func:`harness.validate.species_cv.species_folds` (no species split
across folds), the specific absorption coefficients are recalibrated for the slab
model on the leaves of the other folds (:func:`harness.loop.calibration.calibrate`),
and the held-out leaves' Cab, Car, EWT and LMA are retrieved three ways on the same
points:

``slab-calibrated``  :func:`harness.loop.calibration.fit_calibrated` with the fold's calibrated
    coefficients (model :data:`harness.loop.calibration.STRUCTURE_EFFECTS`, all six
    concentrations, the structure and g free: :data:`RETRIEVAL_FREE`);
``slab-prospect-d``  the same fit with PROSPECT-D's coefficients;
``prospect-d``  PROSPECT-D itself (:func:`harness.fit.prospect_anchor.invert_prospect`).

PROSPECT-D retrieves EWT and LMA from a second fit on 1700-2400 nm alone
(:func:`harness.fit.prospect_anchor.invert_prospect_subdomain`), the domain Féret et al.
(2019) found best for them in PROSPECT inversions; the slab fits take LMA from such a refit
(:data:`harness.loop.calibration.SUBDOMAIN_FIELDS`) and EWT from the whole spectrum.  Every
model's whole-spectrum EWT and LMA are kept beside them (:attr:`LeafRetrieval.whole_spectrum`).

PROSPECT-D's coefficients were calibrated by Féret et al. (2017) on data sets that
include ANGERS, so the two PROSPECT-D columns are not held out; only the
``slab-calibrated`` column is.  The first calibration pass (structure fits with
PROSPECT-D's coefficients) depends only on the leaf, so it is made once and shared
by every fold.  Finally the coefficients are calibrated on every leaf: the table
shipped with the package (:func:`harness.model.prospect_coefficients.read_slab_coefficients`).

References
----------
J.-B. Féret, A. A. Gitelson, S. D. Noble, S. Jacquemoud (2017), PROSPECT-D: Towards
modeling leaf optical properties through a complete lifecycle, Remote Sens. Environ.
193, 204-215.

J.-B. Féret et al. (2019), Estimating leaf mass per area and equivalent water thickness
based on leaf optical properties: Potential and limitations of physical modeling and
machine learning, Remote Sens. Environ. 231, 110959.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from harness.fit.prospect_anchor import invert_prospect, invert_prospect_subdomain
from harness.loop.calibration import (RETRIEVAL_FREE, Calibration, TrainingLeaf, calibrate,
                                      coefficients_from_matrix, fit_calibrated, leaf_absorption)
from harness.model.biochemistry import angers_truth
from harness.model.prospect_coefficients import read_prospect_d
from harness.progress import NO_PROGRESS, Progress
from harness.render.backend import InProcessBackend
from harness.validate.species_cv import SpeciesFold, species_folds

__all__ = ["MODELS", "QUANTITIES", "RETRIEVAL_FREE", "WHOLE_SPECTRUM_QUANTITIES", "FoldOutcome", "LeafRetrieval",
           "SpeciesCV", "retrieve_leaf", "species_cv", "training_set"]

#: The three retrievals, in report order.
MODELS = ("slab-calibrated", "slab-prospect-d", "prospect-d")
#: Retrieved quantity -> (slab field, PROSPECT-D parameter, unit).
QUANTITIES = {
    "Cab": ("chlorophyll", "cab", "ug/cm2"),
    "Car": ("carotenoids", "car", "ug/cm2"),
    "EWT": ("water", "cw", "g/cm2"),
    "LMA": ("dry_matter", "cm", "g/cm2"),
}
#: The quantities whose whole-spectrum values are kept beside the retrieval for every model
#: (module docstring).
WHOLE_SPECTRUM_QUANTITIES = ("EWT", "LMA")


@dataclass(frozen=True)
class LeafRetrieval:
    """One held-out leaf: measured and retrieved quantities (:data:`QUANTITIES` units) per model,
    and each whole-spectrum fit's RMSE of R and of T (unitless).

    ``estimated``: the retrieval (module docstring: some quantities from 1700-2400 nm where the
    leaf has that domain); ``whole_spectrum``: :data:`WHOLE_SPECTRUM_QUANTITIES` from the whole
    spectrum's fit.
    """

    sample_id: str
    species: str
    fold: str
    measured: Mapping[str, float]
    estimated: Mapping[str, Mapping[str, float]]
    fit_rmse: Mapping[str, tuple[float, float]]
    seconds: float
    whole_spectrum: Mapping[str, Mapping[str, float]]


@dataclass(frozen=True)
class FoldOutcome:
    """A fold, and the calibration on the leaves outside it."""

    fold: SpeciesFold
    calibration: Calibration


@dataclass(frozen=True)
class SpeciesCV:
    """Every fold's outcome, every held-out leaf, and the calibration on all leaves."""

    folds: tuple[FoldOutcome, ...]
    leaves: tuple[LeafRetrieval, ...]
    full: Calibration
    iterations: int
    seconds: float


def retrieve_leaf(leaf: TrainingLeaf, calibrated_matrix, refractive_index, *, species: str = "",
                  fold: str = "") -> LeafRetrieval:
    """The three retrievals (module docstring) of one leaf; ``calibrated_matrix``: (n, 6) at its wavelengths."""
    t0 = time.perf_counter()
    wl, r, t = leaf.wavelength_nm, leaf.reflectance, leaf.transmittance
    tables = {"slab-calibrated": coefficients_from_matrix(wl, refractive_index, calibrated_matrix, "calibrated"),
              "slab-prospect-d": read_prospect_d().at(wl)}
    estimated, whole, fit_rmse = {}, {}, {}
    for model, table in tables.items():
        fit = fit_calibrated(wl, r, t, coefficients=table)
        estimated[model] = {q: float(getattr(fit.leaf, field)) for q, (field, _, _) in QUANTITIES.items()}
        whole[model] = {q: float(getattr(fit.whole.leaf, QUANTITIES[q][0])) for q in WHOLE_SPECTRUM_QUANTITIES}
        fit_rmse[model] = (fit.rmse_r, fit.rmse_t)
    anchor = invert_prospect(wl, r, t, leaf.sample_id)
    refit = invert_prospect_subdomain(wl, r, t, anchor) or anchor  # its pigments are the anchor's, held
    estimated["prospect-d"] = {q: float(refit.values[p]) for q, (_, p, _) in QUANTITIES.items()}
    whole["prospect-d"] = {q: float(anchor.values[QUANTITIES[q][1]]) for q in WHOLE_SPECTRUM_QUANTITIES}
    fit_rmse["prospect-d"] = (anchor.rmse_r, anchor.rmse_t)
    measured = {q: leaf.concentrations[field] for q, (field, _, _) in QUANTITIES.items()}
    return LeafRetrieval(leaf.sample_id, species, fold, measured, estimated, fit_rmse, time.perf_counter() - t0,
                         whole)


def training_set(spectra, step_nm: float) -> tuple[list[TrainingLeaf], list[str]]:
    """ANGERS-style leaves as training leaves on every ``step_nm``-th whole nm, and their species.

    Parameters
    ----------
    spectra : sequence of harness.io.spectra.Spectra
        Leaves whose metadata holds the measured concentrations
        (:func:`harness.model.biochemistry.angers_truth`) and ``scientific_name`` or ``species_code``.
    step_nm : float
        Wavelength step (nm): the points at whole multiples of it are kept.

    Returns
    -------
    leaves : list of TrainingLeaf
    species : list of str
        Empty where the metadata names none.

    Raises
    ------
    ValueError
        A leaf without a measured concentration, or with too few points (:class:`TrainingLeaf`).
    """
    leaves, species = [], []
    for s in spectra:
        wl = np.asarray(s.wavelength_nm, dtype=float)
        keep = np.abs(wl / step_nm - np.rint(wl / step_nm)) < 1e-9
        leaves.append(TrainingLeaf(s.sample_id, wl[keep], np.asarray(s.reflectance)[keep],
                                   np.asarray(s.transmittance)[keep], angers_truth(s.metadata)))
        species.append(str(s.metadata.get("scientific_name") or s.metadata.get("species_code") or ""))
    return leaves, species


def _retrieve_task(item, matrix, refractive_index):
    leaf, species, fold = item
    return retrieve_leaf(leaf, matrix, refractive_index, species=species, fold=fold)


def _first_pass_task(leaf: TrainingLeaf):
    """Calibration steps (a)-(b) of one leaf with PROSPECT-D's coefficients (every fold's first pass)."""
    base = read_prospect_d().at(leaf.wavelength_nm)
    return leaf_absorption(leaf, base.refractive_index, base.matrix())


def species_cv(leaves: Sequence[TrainingLeaf], species: Sequence[str], *, iterations: int = 2, n_other: int = 4,
               backend=None, progress: Progress = NO_PROGRESS) -> SpeciesCV:
    """Leave-species-out calibration and retrieval (module docstring).

    Parameters
    ----------
    leaves : sequence of TrainingLeaf
        Every leaf, on one wavelength grid of whole nm in 400-2500 (PROSPECT-D's).
    species : sequence of str
        Each leaf's species (:func:`harness.validate.species_cv.species_folds`).
    iterations : int
        Calibration passes (:func:`harness.loop.calibration.calibrate`).
    n_other : int
        Folds for the species other than the most common one.
    backend : harness.render.backend.Backend, optional
        Runs the per-leaf work (default: this process).
    progress : Progress
        Counts leaves per stage.
    """
    t0 = time.perf_counter()
    if len(species) != len(leaves):
        raise ValueError(f"{len(leaves)} leaves but {len(species)} species labels")
    folds = species_folds(species, n_other=n_other)
    own = backend is None
    backend = backend or InProcessBackend(1, serve=False)
    try:
        first = _stage(backend, _first_pass_task, list(leaves), progress, "calibration pass 1 (PROSPECT-D's K)",
                       [leaf.sample_id for leaf in leaves])
        shared = {a.sample_id: a for a in first}
        outcomes, retrieved = [], []
        for fold in folds:
            held = set(fold.indices)
            train = [leaf for i, leaf in enumerate(leaves) if i not in held]
            cal = calibrate(train, iterations=iterations, first_pass=shared, backend=backend, progress=progress)
            outcomes.append(FoldOutcome(fold, cal))
            items = [(leaves[i], species[i], fold.name) for i in fold.indices]
            task = functools.partial(_retrieve_task, matrix=np.asarray(cal.coefficients.matrix()),
                                     refractive_index=np.asarray(cal.coefficients.refractive_index))
            retrieved += _stage(backend, task, items, progress, f"retrieval, fold {fold.name}",
                                [item[0].sample_id for item in items])
        full = calibrate(list(leaves), iterations=iterations, first_pass=shared, backend=backend, progress=progress)
    finally:
        if own:
            backend.close()
    order = {leaf.sample_id: k for k, leaf in enumerate(leaves)}
    retrieved.sort(key=lambda r: order[r.sample_id])
    return SpeciesCV(tuple(outcomes), tuple(retrieved), full, iterations, time.perf_counter() - t0)


def _stage(backend, fn, items, progress: Progress, label: str, labels) -> list:
    progress.start(len(items), label)
    try:
        return backend.map(fn, items, labels=labels, progress=progress)
    finally:
        progress.close()
