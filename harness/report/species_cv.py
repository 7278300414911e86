"""Tables, figures, prose and manifest of the leave-species-out calibration (``python -m harness calibrate``).

Writes the retrieval of every held-out leaf (measured concentrations from the
ANGERS metadata and the three retrievals; never the measured spectra), the scores
per fold and pooled, the calibration passes, the coefficients beside PROSPECT-D's,
and the text of the calibrated coefficient table shipped with the package
(:func:`coefficient_table_text`).
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from harness.loop.calibration import (CALIBRATED, STRUCTURE_EFFECTS, STRUCTURE_FREE, SUBDOMAIN_FIELDS, SUPPORT_FRACTION,
                                      Calibration)
from harness.loop.closed_loop import retrieval_summary
from harness.loop.species_cv import MODELS, QUANTITIES, RETRIEVAL_FREE, WHOLE_SPECTRUM_QUANTITIES, SpeciesCV
from harness.model.regions import WATER_DRY_MATTER_DOMAIN_NM
from harness.model.prospect_coefficients import (COEFFICIENT_UNITS, SLAB_TABLE, SLAB_TABLE_VERSION, format_table,
                                                 read_prospect_d)
from harness.render.forward import ForwardResult
from harness.report.figures import pyplot, save_figures
from harness.report.html import write_index_html
from harness.report.manifest import build_manifest, package_versions, write_manifest
from harness.report.tables import markdown_table, write_tables
from harness.scene.batch import MediaQuality

__all__ = ["calibration_rows", "coefficient_table_text", "fold_markdown", "fold_rows", "pooled_markdown",
           "pooled_scores", "retrieval_rows", "setup_markdown", "write_species_cv"]

#: A slab field's quantity name in the prose.
_NAMES = {field: q for q, (field, _, _) in QUANTITIES.items()}
#: Display scale of each quantity in the report's tables (EWT and LMA in mg/cm2 read better).
_SHOWN = {"Cab": (1.0, "ug/cm2"), "Car": (1.0, "ug/cm2"), "EWT": (1000.0, "mg/cm2"), "LMA": (1000.0, "mg/cm2")}


def retrieval_rows(cv: SpeciesCV) -> tuple[list[str], list[list]]:
    """One row per held-out leaf: fold, species, measured and retrieved quantities, the whole-spectrum
    EWT and LMA (``<q>_<model>_whole``), fit RMSEs (no times: they change from run to run, and the
    table is tracked)."""
    header = ["sample_id", "species", "fold"]
    for q, (_, _, unit) in QUANTITIES.items():
        header += [f"{q}_measured_{unit}"] + [f"{q}_{m}" for m in MODELS]
        if q in WHOLE_SPECTRUM_QUANTITIES:
            header += [f"{q}_{m}_whole" for m in MODELS]
    header += [f"rmse_{rt}_{m}" for m in MODELS for rt in ("r", "t")]
    rows = []
    for leaf in cv.leaves:
        row = [leaf.sample_id, leaf.species, leaf.fold]
        for q in QUANTITIES:
            row += [leaf.measured[q]] + [leaf.estimated[m][q] for m in MODELS]
            if q in WHOLE_SPECTRUM_QUANTITIES:
                row += [leaf.whole_spectrum[m][q] for m in MODELS]
        row += [v for m in MODELS for v in leaf.fit_rmse[m]]
        rows.append(row)
    return header, rows


def _scores(leaves, model: str, quantity: str, whole: bool = False) -> dict:
    """retrieval_summary of one model and quantity; ``whole``: the whole-spectrum EWT or LMA."""
    return retrieval_summary([(leaf.whole_spectrum if whole else leaf.estimated)[model][quantity] for leaf in leaves],
                             [leaf.measured[quantity] for leaf in leaves])


def fold_rows(cv: SpeciesCV) -> tuple[list[str], list[list]]:
    """Scores per fold (and ``pooled``), model and quantity: n, RMSE, bias, R^2 (quantity units)."""
    header = ["fold", "leaves", "species", "training_leaves", "model", "quantity", "unit", "n", "rmse", "bias", "r2"]
    rows = []
    groups = [(o.fold.name, [leaf for leaf in cv.leaves if leaf.fold == o.fold.name], len(o.fold.species),
               len(o.calibration.training)) for o in cv.folds]
    groups.append(("pooled", list(cv.leaves), sum(len(o.fold.species) for o in cv.folds), len(cv.leaves)))
    for name, leaves, species, training in groups:
        for model in MODELS:
            for q, (_, _, unit) in QUANTITIES.items():
                s = _scores(leaves, model, q)
                rows.append([name, len(leaves), species, training, model, q, unit, s["n"], s["rmse"], s["bias"],
                             s["r2"]])
    return header, rows


def pooled_scores(cv: SpeciesCV) -> dict[str, dict[str, dict]]:
    """{quantity: {model: retrieval_summary}} over every held-out leaf."""
    return {q: {m: _scores(cv.leaves, m, q) for m in MODELS} for q in QUANTITIES}


def calibration_rows(cv: SpeciesCV) -> tuple[list[str], list[list]]:
    """Each calibration's passes: median structure-fit RMSE, median RMSE with per-wavelength tau_a,
    median NNLS misfit, median relative change of the calibrated K (no times: they change from run
    to run, and the table is tracked)."""
    header = ["calibration", "training_leaves", "pass", "structure_rmse", "inverted_rmse", "nnls_misfit",
              "k_change"]
    rows = []
    for name, cal in [(f"without {o.fold.name}", o.calibration) for o in cv.folds] + [("all leaves", cv.full)]:
        for it in cal.iterations:
            rows.append([name, len(cal.training), it.iteration, it.structure_rmse, it.inverted_rmse, it.misfit,
                         it.change])
    return header, rows


def coefficient_rows(cal: Calibration) -> tuple[list[str], list[list]]:
    """The all-leaves table beside PROSPECT-D's at its wavelengths (COEFFICIENT_UNITS)."""
    base = read_prospect_d().at(cal.coefficients.wavelength_nm)
    header = ["wavelength_nm"] + [f"{c}_{w}" for c in CALIBRATED for w in ("slab", "prospect_d")] + ["nnls_misfit"]
    rows = [[float(wl)] + [v for c in CALIBRATED for v in (float(cal.coefficients.specific[c][k]),
                                                          float(base.specific[c][k]))] + [float(cal.misfit[k])]
            for k, wl in enumerate(cal.coefficients.wavelength_nm)]
    return header, rows


def coefficient_table_text(cal: Calibration, *, command: str, training: str, date: str | None = None) -> str:
    """The calibrated table as :func:`harness.model.prospect_coefficients.parse_table` reads it, with a
    header block: provenance, date, command, training set, model."""
    date = date or datetime.date.today().isoformat()
    units = ", ".join(f"{c} {COEFFICIENT_UNITS[c]}" for c in COEFFICIENT_UNITS)
    comments = [
        f"Specific absorption coefficients of the povleaf-harness slab model, version {SLAB_TABLE_VERSION}.",
        f"Made {date} by: {command}",
        f"Training set: {training}.",
        f"Model: effects {' + '.join(STRUCTURE_EFFECTS)} (harness.loop.effects), adding-doubling slab tables",
        f"interpolated in g; per leaf the structure ({', '.join(STRUCTURE_FREE)}, surface.alpha_deg, the",
        "two layers' shares of absorption and scattering) fitted at",
        "the measured concentrations with the absorption projected out per wavelength, then tau_a per",
        "wavelength, then weighted NNLS per wavelength (harness.loop.calibration,",
        f"{len(cal.iterations)} pass(es)). Calibrated: {', '.join(CALIBRATED)}, where",
        f"PROSPECT-D's K exceeds {SUPPORT_FRACTION:g} of its maximum; elsewhere, for chlorophyll and",
        "carotenoids (they covary across the training leaves, so their K cannot be told apart), and for",
        "anthocyanins and brown pigments (not measured in ANGERS; held at 0 in the calibration), PROSPECT-D's K.",
        "Refractive index: PROSPECT-D's. Starting table: PROSPECT-D (Feret et al. 2017, Remote Sens.",
        "Environ. 193, 204-215, dataSpec_PDB.m as shipped in prosail). Data: ANGERS 2003 (Feret et al. 2008,",
        "Remote Sens. Environ. 112, 3030-3043).",
        f"Units: wavelength nm, refractive index unitless, {units}.",
        "Wavelengths: the calibration grid; harness.model.prospect_coefficients.ProspectCoefficients.at",
        "interpolates linearly between rows.",
    ]
    return format_table(cal.coefficients, comments)


def _retrieval_figure(cv: SpeciesCV):
    plt = pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.2))
    marks = {"slab-calibrated": ("o", "tab:red"), "slab-prospect-d": ("s", "tab:blue"), "prospect-d": ("^", "0.3")}
    for ax, (q, (_, _, unit)) in zip(axes, QUANTITIES.items()):
        scale, shown = _SHOWN[q]
        measured = np.array([leaf.measured[q] for leaf in cv.leaves]) * scale
        for m in MODELS:
            est = np.array([leaf.estimated[m][q] for leaf in cv.leaves]) * scale
            marker, colour = marks[m]
            s = _scores(cv.leaves, m, q)
            ax.scatter(measured, est, s=9, marker=marker, color=colour, alpha=0.6,
                       label=f"{m}: RMSE {s['rmse'] * scale:.3g}, R² {s['r2']:.2f}")
        every = np.concatenate([measured] + [np.array([leaf.estimated[m][q] for leaf in cv.leaves]) * scale
                                             for m in MODELS])
        lo, hi = 0.0, max(float(np.nanmax(every)), 1e-12) * 1.05  # every point on the axes, outliers too
        ax.plot([lo, hi], [lo, hi], color="k", lw=0.8)
        ax.set_xlim(lo, hi), ax.set_ylim(lo, hi)
        ax.set_xlabel(f"measured {q} [{shown}]")
        ax.set_ylabel(f"retrieved {q} [{shown}]")
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Held-out species (leave-species-out): retrieved against measured")
    fig.tight_layout()
    return fig


def _coefficient_figure(cal: Calibration):
    """The all-leaves K of the calibrated constituents beside PROSPECT-D's, on a log axis over the whole
    range."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(CALIBRATED), figsize=(4 * len(CALIBRATED), 4.0), squeeze=False)
    axes = axes[0]
    wl = cal.coefficients.wavelength_nm
    base = read_prospect_d().at(wl)
    for ax, c in zip(axes, CALIBRATED):
        ax.plot(wl, cal.coefficients.specific[c], color="tab:red", lw=1.4, marker=".", ms=3,
                label=f"slab, {len(cal.training)} leaves")
        ax.plot(wl, base.specific[c], color="k", lw=1.0, ls="--", label="PROSPECT-D")
        ax.set_yscale("log")
        positive = base.specific[c][base.specific[c] > 0]
        ax.set_ylim(positive.max() * 1e-4, positive.max() * 5)
        ax.set_xlabel("wavelength [nm]")
        ax.set_ylabel(f"K {c} [{COEFFICIENT_UNITS[c]}]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def pooled_markdown(cv: SpeciesCV) -> str:
    """The pooled scores beside PROSPECT-D: what the models are, the table, the goal met or missed,
    the whole-spectrum EWT and LMA, and the caveat (markdown; report.md and the generalisation report)."""
    pooled = pooled_scores(cv)
    rows, verdicts = [], []
    for q, (_, _, unit) in QUANTITIES.items():
        scale, shown = _SHOWN[q]
        cells = [f"{pooled[q][m]['rmse'] * scale:.3g} ({pooled[q][m]['r2']:.2f})" for m in MODELS]
        ours = pooled[q]["slab-calibrated"]["rmse"]
        rival = pooled[q]["prospect-d"]["rmse"]
        plain = _scores(cv.leaves, "prospect-d", q, whole=True)["rmse"] if q in WHOLE_SPECTRUM_QUANTITIES else rival
        verdicts.append((q, ours <= rival, ours <= plain))
        rows.append([q, shown, *cells, "met" if ours <= rival else "missed", "met" if ours <= plain else "missed"])
    whole_rows = []
    for q in WHOLE_SPECTRUM_QUANTITIES:
        scale, shown = _SHOWN[q]
        whole_rows.append([q, shown, *(f"{(w := _scores(cv.leaves, m, q, whole=True))['rmse'] * scale:.3g} "
                                       f"({w['r2']:.2f})" for m in MODELS)])
    lo, hi = WATER_DRY_MATTER_DOMAIN_NM
    met = [q for q, ok, _ in verdicts if ok]
    missed = [q for q, ok, _ in verdicts if not ok]
    missed_plain = [q for q, _, ok in verdicts if not ok]
    return f"""Models: **slab-calibrated** = the slab ({' + '.join(STRUCTURE_EFFECTS)}; fitted: {', '.join(RETRIEVAL_FREE)},
the surface's half-angle and the layers' shares) with the fold's recalibrated coefficients; **slab-prospect-d** = the same fit
with PROSPECT-D's coefficients; **prospect-d** = a PROSPECT-D inversion (prosail) on the same points.
PROSPECT-D takes {' and '.join(WHOLE_SPECTRUM_QUANTITIES)} from a second fit on {lo:g}-{hi:g} nm alone (N, EWT and LMA
refitted from the whole-spectrum fit, the pigments held), the domain Féret et al. (2019) found best for
them when PROSPECT is inverted on R and T (`harness.model.regions`); the slab fits take
{' and '.join(_NAMES[f] for f in SUBDOMAIN_FIELDS)} from such a refit (water, dry matter, the structure and the effects' parameters
free) and the rest from the whole spectrum. Goal: slab-calibrated no worse (RMSE) than PROSPECT-D
(`goal`), and than PROSPECT-D's whole-spectrum inversion (`goal, whole-spectrum PROSPECT-D`).

{markdown_table(["quantity", "unit", *MODELS, "goal", "goal, whole-spectrum PROSPECT-D"], rows)}
Goal met for {', '.join(met) or 'none'}; missed for {', '.join(missed) or 'none'}. Against PROSPECT-D inverted on the
whole spectrum: missed for {', '.join(missed_plain) or 'none'}.

The same fits' {' and '.join(WHOLE_SPECTRUM_QUANTITIES)} from the whole spectrum (400-2450 nm), RMSE (R^2):

{markdown_table(["quantity", "unit", *MODELS], whole_rows)}
**Caveat: PROSPECT-D is not held out.** Its coefficients were calibrated by Féret et al. (2017) on
data sets that include ANGERS, so both PROSPECT-D columns have seen these leaves (and species);
only the slab-calibrated column is a held-out score.
"""


def fold_markdown(cv: SpeciesCV) -> str:
    """The per-fold RMSE table, slab-calibrated / slab-prospect-d / prospect-d, and the folds' species."""
    fold_lines = []
    for o in cv.folds:
        leaves = [leaf for leaf in cv.leaves if leaf.fold == o.fold.name]
        cells = []
        for q in QUANTITIES:
            scale, _ = _SHOWN[q]
            cells.append(" / ".join(f"{_scores(leaves, m, q)['rmse'] * scale:.3g}" for m in MODELS))
        fold_lines.append([o.fold.name, len(leaves), len(o.fold.species), len(o.calibration.training), *cells])
    folds_md = "\n".join(f"- `{o.fold.name}` ({len(o.fold)} leaves): {', '.join(o.fold.species)}" for o in cv.folds)
    table = markdown_table(["fold", "leaves", "species", "training leaves",
                            *(f"{q} [{_SHOWN[q][1]}]" for q in QUANTITIES)], fold_lines)
    return f"""{table}
Folds:
{folds_md}
"""


def setup_markdown(cv: SpeciesCV, *, step_nm: float, n_leaves: int) -> str:
    """How the folds were made and what is recalibrated (a paragraph)."""
    pigment_r = float(np.corrcoef([leaf.measured["Cab"] for leaf in cv.leaves],
                                  [leaf.measured["Car"] for leaf in cv.leaves])[0, 1])
    return f"""{n_leaves} ANGERS leaves, {step_nm:g} nm steps in 400-2450 nm. Folds: *Acer pseudoplatanus* on its own,
the other species dealt to {len(cv.folds) - 1} folds by species (`harness.validate.species_cv`; no
species in two folds). Per fold the specific absorption coefficients of {' and '.join(c.replace('_', ' ') for c in CALIBRATED)}
are recalibrated for the slab model on the other folds' leaves (`harness.loop.calibration`,
{cv.iterations} pass{'' if cv.iterations == 1 else 'es'}; the pigments keep PROSPECT-D's: chlorophyll and carotenoids covary across
these leaves, r = {pigment_r:.2f}, and their K cannot be told apart), then the held-out leaves are fitted with them.
"""


def markdown(cv: SpeciesCV, *, command: str, step_nm: float, n_leaves: int) -> str:
    """report.md: the pooled table beside PROSPECT-D, the goal met or missed, per-fold scores, caveats."""
    cal_rows = calibration_rows(cv)[1]
    return f"""# Leave-species-out retrieval with coefficients recalibrated for the slab

{setup_markdown(cv, step_nm=step_nm, n_leaves=n_leaves)}
Rerun: `{command}`

## Pooled over every held-out leaf: RMSE (R^2)

{pooled_markdown(cv)}
## Per fold: RMSE slab-calibrated / slab-prospect-d / prospect-d

{fold_markdown(cv)}
## Calibration passes

structure_rmse: median over the training leaves of the RMSE of R and T with the measured
concentrations and the coefficients going into the pass; inverted_rmse: the same with the
absorption depth free per wavelength (what any coefficients could reach with those structures);
nnls_misfit: median over wavelengths of the weighted relative misfit of tau_a = sum C K;
k_change: median relative change of the calibrated K.

{markdown_table(calibration_rows(cv)[0], cal_rows)}
Files: `retrieval.csv` (per held-out leaf: measured and retrieved quantities, the whole-spectrum
EWT and LMA as `*_whole`, fit RMSEs),
`folds.csv` (scores per fold and pooled), `calibration.csv` (the passes), `coefficients.csv` (the
all-leaves table beside PROSPECT-D's), `retrieval.png`, `coefficients.png`. The all-leaves table
ships as `harness/{SLAB_TABLE}`
(`harness.model.prospect_coefficients.read_slab_coefficients`). Wall time and workers: `run.json`.
"""


def write_species_cv(folder, cv: SpeciesCV, *, argv: Sequence[str], step_nm: float, source: str,
                     wall_seconds: float, workers: int) -> list[str]:
    """report.md, CSV tables, figures, manifest.json (and untracked run.json) and index.html into ``folder``.

    Returns
    -------
    list of str
        The file names written, the manifest and the page last.
    """
    folder = Path(folder)
    tables = {"retrieval.csv": retrieval_rows(cv), "folds.csv": fold_rows(cv), "calibration.csv": calibration_rows(cv),
              "coefficients.csv": coefficient_rows(cv.full)}
    outputs = write_tables(folder, tables)
    outputs += save_figures(folder, {"retrieval.png": _retrieval_figure(cv), "coefficients.png": _coefficient_figure(cv.full)})
    command = "python -m harness " + " ".join(argv)
    (folder / "report.md").write_text(markdown(cv, command=command, step_nm=step_nm, n_leaves=len(cv.leaves)))
    outputs += ["report.md", "manifest.json"]
    manifest = build_manifest(list(argv), None, MediaQuality(), ForwardResult(np.zeros(0), np.zeros(0)), outputs)
    manifest.update(note="leave-species-out calibration of the slab's absorption coefficients and retrieval beside "
                    "PROSPECT-D; no renders (adding-doubling tables)", source=source, step_nm=step_nm,
                    iterations=cv.iterations, folds=[{"name": o.fold.name, "species": list(o.fold.species),
                                                      "leaves": len(o.fold)} for o in cv.folds],
                    packages_loop=package_versions(("prosail", "iadpython")))
    write_manifest(folder / "manifest.json", manifest)
    (folder / "run.json").write_text(json.dumps({"wall_seconds": round(wall_seconds, 1), "workers": workers},
                                                indent=2) + "\n")
    write_index_html(folder)
    return outputs + ["index.html"]
