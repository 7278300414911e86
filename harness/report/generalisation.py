"""Tables, prose and manifest of the generalisation run (``python -m harness generalise``)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import asdict
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from harness.loop.closed_loop import retrieval_summary
from harness.loop.generalisation import CaseOutcome, rates, signal_band
from harness.loop.runner import QUANTITIES, LeafLoop, LoopConfig, default_candidates
from harness.loop.species_cv import SpeciesCV
from harness.loop.verdict import VERDICT_RATIO
from harness.render.forward import ForwardResult
from harness.report.html import write_index_html
from harness.report.manifest import build_manifest, package_versions, write_manifest
from harness.report.species_cv import fold_markdown, fold_rows, pooled_markdown, setup_markdown
from harness.report.tables import markdown_table, write_tables
from harness.scene.batch import MediaQuality

__all__ = ["case_rows", "rate_rows", "stability_rows", "retrieval_rows", "write_generalisation"]

_RATE_COLUMNS = ("cases", "nulls", "false_claim_nulls", "false_claim_all", "false_instrument_nulls",
                 "instrument_detection",
                 "surface_detection", "explained_in_library", "unexplained_out_of_library", "median_ratio_in_library")


def case_rows(outcomes: Mapping[str, Sequence[CaseOutcome]]) -> tuple[list[str], list[list]]:
    """One row per model and case: what it had, what the loop added, the verdict."""
    header = ["model", "case", "engine", "effects", "in_library", "expected", "added", "false_claims", "missed",
              "verdict", "noise_ratio", "where", "g_true", "g_fit", "prospect5_weight", "branches",
              "instrument_signal", "seconds"]
    rows = []
    for model, items in outcomes.items():
        for o in items:
            rows.append([model, o.name, o.engine, "+".join(o.effects) or "-", o.in_library,
                         "+".join(o.expected) or "-", "+".join(o.added) or "-", "+".join(o.false_claims) or "-",
                         "+".join(o.missed) or "-", o.verdict, o.ratio, o.where or "-", o.g_true, o.g_fit,
                         o.prospect5_weight, o.branches, o.instrument_signal, o.seconds])
    return header, rows


def rate_rows(outcomes: Mapping[str, Sequence[CaseOutcome]]) -> tuple[list[str], list[list]]:
    """Rates per model: over all cases, per engine (suite), and per effect kind."""
    header = ["model", "group", *_RATE_COLUMNS]
    rows = []
    for model, items in outcomes.items():
        groups: dict[str, list[CaseOutcome]] = defaultdict(list)
        for o in items:
            groups["all"].append(o)
            groups[f"engine {o.engine}"].append(o)
            groups[f"effect {'+'.join(o.effects) or 'null'}"].append(o)
            if "bandpass" in o.expected:
                groups[f"instrument signal chi2 {signal_band(o.instrument_signal)}"].append(o)
        for name, group in groups.items():
            r = rates(group)
            rows.append([model, name, *(r[c] for c in _RATE_COLUMNS)])
    return header, rows


def retrieval_rows(outcomes: Mapping[str, Sequence[CaseOutcome]]) -> tuple[list[str], list[list]]:
    """Retrieval of the synthetic leaves' biochemistry: the loop's final fit beside the PROSPECT-D anchor,
    per model and engine (on prospect-d cases the anchor is the generating model)."""
    header = ["model", "engine", "quantity", "unit", "n", "rmse_loop", "r2_loop", "rmse_prospect_d", "r2_prospect_d"]
    rows = []
    for model, items in outcomes.items():
        for engine in sorted({o.engine for o in items}):
            group = [o for o in items if o.engine == engine]
            for q, spec in QUANTITIES.items():
                truth = [o.truth.get(q) for o in group]
                truth = [np.nan if v is None else v for v in truth]
                loop = retrieval_summary([o.retrieved[q] for o in group], truth)
                anchor = retrieval_summary([o.anchor[q] for o in group], truth)
                rows.append([model, engine, q, spec[3], loop["n"], loop["rmse"], loop["r2"], anchor["rmse"],
                             anchor["r2"]])
    return header, rows


def stability_rows(stability: Mapping[str, Sequence[tuple[str, LeafLoop]]]) -> tuple[list[str], list[list]]:
    """One row per model, leaf and variant: effects added and verdict, and whether both match the 1 nm run."""
    header = ["model", "leaf", "variant", "points", "added", "physical_added", "verdict", "noise_ratio",
              "same_physical_as_1nm", "same_verdict_as_1nm"]
    rows = []
    for model, runs in stability.items():
        reference = {}
        for label, result in runs:
            physical = "+".join(sorted(e for e in result.loop.added if e != "bandpass")) or "-"
            key = result.leaf.sample_id
            if label == "step 1 nm":
                reference[key] = (physical, result.loop.verdict.label)
            ref = reference.get(key, (None, None))
            rows.append([model, key, label, result.wavelength_nm.size, "+".join(result.loop.added) or "-", physical,
                         result.loop.verdict.label, result.loop.verdict.ratio, physical == ref[0],
                         result.loop.verdict.label == ref[1]])
    return header, rows


def _rate_sentence(model: str, r: Mapping[str, float]) -> str:
    pct = lambda x: "n/a" if not np.isfinite(x) else f"{100 * x:.0f}%"  # noqa: E731
    return (f"- **{model}**: {int(r['cases'])} cases ({int(r['nulls'])} nulls).  False claims on nulls "
            f"{pct(r['false_claim_nulls'])} (target <= 5%), on all cases {pct(r['false_claim_all'])}; an "
            f"instrument effect claimed on a null {pct(r['false_instrument_nulls'])}; in-library "
            f"instrument effects detected {pct(r['instrument_detection'])} (target >= 90%); surface detected "
            f"{pct(r['surface_detection'])}; in-library cases explained within {VERDICT_RATIO:g} x the noise "
            f"{pct(r['explained_in_library'])} (target 100%; median ratio {r['median_ratio_in_library']:.2f}); "
            f"out-of-library cases ending 'unexplained residual' {pct(r['unexplained_out_of_library'])} "
            "(target >= 90%).")


def _retrieval_cv_markdown(cv: SpeciesCV, step_nm: float) -> list[str]:
    """The leave-species-out section: the retrieval ``loop`` adds, held out by species, beside PROSPECT-D."""
    return [
        "## Retrieval on species it was not calibrated on (leave-species-out within ANGERS)",
        "",
        "The retrieval that `loop` adds to every leaf (`<quantity>_calibrated` in `leaves.csv`: the two-layer "
        "slab with water and dry-matter K recalibrated for it) scored the way its coefficients were made, but "
        "with each fold's coefficients calibrated on the other folds' species only, beside PROSPECT-D on the "
        "same held-out leaves.  " + setup_markdown(cv, step_nm=step_nm, n_leaves=len(cv.leaves)).replace("\n", " ").strip(),
        "",
        "Pooled over every held-out leaf, RMSE (R^2):",
        "",
        pooled_markdown(cv),
        "Per fold, RMSE slab-calibrated / slab-prospect-d / prospect-d:",
        "",
        fold_markdown(cv),
        "Scores per fold and pooled: `retrieval_cv.csv`.  Per held-out leaf, and the calibration passes: "
        "`python -m harness calibrate` (`results/retrieval-species-cv/`).",
        "",
    ]


def markdown(outcomes, stability, tabs, *, config: LoopConfig, command: str, seed: int, wall_seconds: float,
             workers: int, stability_source: str, retrieval_cv: SpeciesCV | None = None,
             cv_step_nm: float | None = None) -> str:
    """The report.md text."""
    lines = [
        "# The closed loop on leaves it was not developed on",
        "",
        "Synthetic leaves from engines other than the fit model (`harness.validate.synthetic_leaves`, seed "
        f"{seed}): iadpython adding-doubling slabs with dielectric boundaries (n 1.35-1.55, g 0.4-0.85), "
        "prosail's PROSPECT-D and PROSPECT-5 (PROSPECT-PRO is not in prosail 2.0.5); white noise 1 sigma = "
        "0.001, given to the loop as the noise; nulls and null twins, in-library instrument effects (Gaussian "
        "bandpass 5-15 nm FWHM, wavelength offsets 1-4 nm) and effects outside the library (stray light "
        "0.005-0.02, a reflectance gain 0.93-0.97).  Right answers (`harness.loop.generalisation`): `surface` "
        "where the leaf has an index step at its faces, `bandpass` where the case has a bandpass or offset, "
        "`two_layer` never; out-of-library effects should end as 'unexplained residual'.  PROSPECT's leaves "
        "are piles of plates that scatter at their faces: `plate_stack` (offered to the free-g model) is that "
        "structure, faces included, and counts as the surface answer on PROSPECT leaves and as a false claim on "
        "iadpython slabs; a two_layer is a false claim everywhere (not an instrument claim).",
        "",
        f"Loop settings: {config.step_nm:g} nm grid as sampled, engine {config.engine}, candidates "
        f"{'; '.join(f'{m}: ' + ', '.join(default_candidates(m, config.engine)) for m in outcomes)}, BIC "
        f"threshold {config.bic_threshold:g}, CV gain > {config.cv_min_gain:.0%}, {config.cv_blocks} CV folds.  "
        "Models: `fixed-g` (g 0.5, PROSPECT-D's index, lag-1 effective n) and `free-g` (g fitted, and the faces' "
        "index: the plate interfaces' scale, or the exact faces' shift and dispersion; one effective point per "
        "10 nm).  `dielectric_faces` (exact Fresnel faces), `surface` (PROSPECT's plate interfaces) and "
        "`plate_stack` (a pile of plates with their faces) all count as the surface answer.",
        "",
        f"Rerun: `{command}`  ({wall_seconds:.0f} s wall, {workers} worker process{'es' if workers > 1 else ''}).",
        "",
        "## Rates",
        "",
        *(_rate_sentence(m, rates(items)) for m, items in outcomes.items()),
        "",
        "Per suite (engine), per effect, and for the cases with in-library instrument effects per band of "
        "their size (`instrument signal chi2`: the chi^2 of the change those effects make, in noise units, "
        "`harness.validate.synthetic_leaves.instrument_signal`; the free-g loop's BIC at 5 nm cannot find a "
        "change below about 44, and a fit absorbs part of any change): `rates.csv`; every case: `cases.csv`.",
        "",
        markdown_table(*tabs["rates.csv"]),
        "",
        "## Sampling and smoothing",
        "",
        f"{stability_source}: each leaf at 1, 2, 5 and 10 nm, and after 2, 6 and 10 nm FWHM Gaussian bandpasses "
        "sampled at 5 nm.  The same physical effects (surface, two_layer) and the same verdict as the 1 nm "
        "run is the target; a bandpass may rightly be added to a smoothed variant.",
        "",
        markdown_table(*tabs["stability.csv"]),
        "",
        "## Retrieval of the synthetic biochemistry",
        "",
        "The loop's final fit beside a PROSPECT-D inversion (`prosail`) of the same spectra.  On prospect-d "
        "cases PROSPECT-D is the generating model, so its figures there are a floor, not a rival.",
        "",
        markdown_table(*tabs["retrieval.csv"]),
        "",
    ]
    if retrieval_cv is not None:
        lines += _retrieval_cv_markdown(retrieval_cv, cv_step_nm)
    return "\n".join(lines)


def write_generalisation(folder, outcomes: Mapping[str, Sequence[CaseOutcome]],
                         stability: Mapping[str, Sequence[tuple[str, LeafLoop]]], *, config: LoopConfig,
                         argv: list[str], seed: int, wall_seconds: float, workers: int,
                         stability_source: str, retrieval_cv: SpeciesCV | None = None,
                         cv_step_nm: float | None = None) -> list[str]:
    """cases.csv, rates.csv, stability.csv, retrieval.csv, report.md, manifest.json and index.html into ``folder``;
    with ``retrieval_cv`` (its wavelength step ``cv_step_nm``) also retrieval_cv.csv and its section.

    Returns
    -------
    list of str
        The file names written, the manifest and the page (:mod:`harness.report.html`) last.
    """
    folder = Path(folder)
    tabs = {"cases.csv": case_rows(outcomes), "rates.csv": rate_rows(outcomes),
            "stability.csv": stability_rows(stability), "retrieval.csv": retrieval_rows(outcomes)}
    if retrieval_cv is not None:
        if cv_step_nm is None:
            raise ValueError("retrieval_cv needs its cv_step_nm")
        tabs["retrieval_cv.csv"] = fold_rows(retrieval_cv)
    outputs = write_tables(folder, tabs) + ["report.md", "manifest.json"]
    command = "python -m harness " + " ".join(argv)
    (folder / "report.md").write_text(markdown(outcomes, stability, tabs, config=config, command=command, seed=seed,
                                               wall_seconds=wall_seconds, workers=workers,
                                               stability_source=stability_source, retrieval_cv=retrieval_cv,
                                               cv_step_nm=cv_step_nm))
    manifest = build_manifest(argv, None, MediaQuality(),
                              ForwardResult(np.zeros(0), np.zeros(0)), outputs)
    manifest.update(note="synthetic leaves from independent engines through the closed loop; no renders unless "
                    "the engine is povray", loop_config=asdict(config), seed=seed, wall_seconds=round(wall_seconds, 1),
                    jobs=workers, stability_source=stability_source,
                    packages_loop=package_versions(("prosail", "iadpython")))
    if retrieval_cv is not None:
        manifest.update(retrieval_cv={"step_nm": cv_step_nm, "iterations": retrieval_cv.iterations,
                                      "leaves": len(retrieval_cv.leaves),
                                      "folds": [{"name": o.fold.name, "species": list(o.fold.species),
                                                 "leaves": len(o.fold)} for o in retrieval_cv.folds]})
    write_manifest(folder / "manifest.json", manifest)
    write_index_html(folder)
    return outputs + ["index.html"]
