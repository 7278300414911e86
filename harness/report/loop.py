"""The report of the closed loop over measured leaves (:mod:`harness.loop.runner`, ``python -m harness loop``).

From the per-leaf results (:class:`harness.loop.runner.LeafLoop`): the CSV
tables (:func:`tables`: before/after by spectral region, every scored candidate,
evidence per effect, retrieval against the measured biochemistry, one row per
leaf), the markdown report (:func:`markdown`), the figures (:func:`figures`),
and :func:`write_loop_report`, which writes them with the manifest into a run
folder.  Regions are :data:`harness.model.regions.REGIONS`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from harness.loop.closed_loop import CORRELATION_LENGTH_NM, STRUCTURE_RATIO, FitResult, effective_points, \
    lag1_autocorrelation, retrieval_summary
from harness.loop.verdict import EXPLAINED, UNEXPLAINED, VERDICT_RATIO
from harness.loop.runner import QUANTITIES, LeafLoop, LoopConfig, base_effects
from harness.model.biochemistry import leaf_params
from harness.model.params import PARAM_COLUMNS, LeafParams
from harness.model.prospect_coefficients import read_prospect_d
from harness.model.regions import REGIONS, region_masks
from harness.render.forward import ForwardResult
from harness.report.figures import pyplot, save_figures
from harness.report.export import export_loop_leaves
from harness.report.html import write_index_html
from harness.report.manifest import build_manifest, package_versions, write_manifest
from harness.report.tables import markdown_table, write_tables
from harness.scene.batch import MediaQuality
from harness.tools import rmse

__all__ = ["RESIDUAL_COLUMNS", "before_after_rows", "effect_rows", "figures", "leaf_rows", "markdown",
           "nothing_added_sentences", "read_residual_quantiles", "region_rmse", "residual_quantile_rows",
           "residuals_figure", "retrieval_figure", "retrieval_rows", "step_rows", "tables", "write_loop_report"]


def region_rmse(wavelength_nm, residual_r, residual_t) -> dict[str, tuple[float, float]]:
    """RMSE of the residuals overall and in each spectral region.

    Parameters
    ----------
    wavelength_nm : array_like
        Wavelengths of the residuals, nm.
    residual_r, residual_t : array_like
        Model minus measured R and T (reflectance units); NaN where not fitted.

    Returns
    -------
    dict
        ``{"all" and each name of harness.model.regions.REGIONS: (RMSE R, RMSE T)}``.
    """
    r, t = np.asarray(residual_r, dtype=float), np.asarray(residual_t, dtype=float)
    out = {"all": (rmse(r), rmse(t))}
    for name, sel in region_masks(wavelength_nm).items():
        out[name] = (rmse(r[sel]), rmse(t[sel]))
    return out


def _residuals_of(result: LeafLoop, what) -> tuple[np.ndarray, np.ndarray]:
    """Model minus measured R and T of ``what`` (a FitResult or a ProspectFit) on the leaf's points."""
    return what.model_r - result.reflectance, what.model_t - result.transmittance


def _anchor_values(result: LeafLoop) -> dict[str, float]:
    if result.anchor is None:
        return {q: float("nan") for q in QUANTITIES}
    return {q: float(result.anchor.values[p]) for q, (_, p, _, _) in QUANTITIES.items()}


#: The retrieval row and column label of :attr:`LeafLoop.calibrated` (``loop --calibrated-retrieval``).
CALIBRATED_MODEL = "calibrated two-layer slab"


def _any_calibrated(results: Sequence[LeafLoop]) -> bool:
    """Whether the run retrieved its leaves with the calibrated slab as well."""
    return any(r.calibrated is not None for r in results)


def _calibrated_values(result: LeafLoop) -> dict[str, float]:
    if result.calibrated is None:
        return {q: float("nan") for q in QUANTITIES}
    return _slab_values(result.calibrated)


def _slab_values(fit: FitResult) -> dict[str, float]:
    return {q: float(getattr(fit.leaf, f)) for q, (f, _, _, _) in QUANTITIES.items()}


def _region_columns() -> list[str]:
    cols = ["rmse_R", "rmse_T"]
    for name in REGIONS:
        cols += [f"rmse_R_{name}", f"rmse_T_{name}"]
    return cols


def _region_values(regions: Mapping[str, tuple[float, float]]) -> list[float]:
    vals = list(regions["all"])
    for name in REGIONS:
        vals += list(regions[name])
    return vals


def before_after_rows(results: Sequence[LeafLoop]) -> tuple[list[str], list[list]]:
    """Median over leaves of the RMSE, overall and by region, R and T apart, per stage.

    Stages: baseline (single scattering + sphere), declared base (+ multiple
    scattering), after loop step 1, 2, ... (a leaf whose loop stopped earlier
    keeps its last model), final, and the PROSPECT-D anchor.
    """
    header = ["stage", "effects", "leaves", *_region_columns()]
    per_leaf_stages = [r.stages() for r in results]
    n_steps = max(len(s) for s in per_leaf_stages) - 2
    rows = []

    def row(label, effects_text, region_dicts):
        values = np.array([_region_values(d) for d in region_dicts])
        rows.append([label, effects_text, len(region_dicts), *np.nanmedian(values, axis=0)])

    row("baseline: single scattering", "+".join(results[0].baseline.effects),
        [region_rmse(r.wavelength_nm, *_residuals_of(r, r.baseline)) for r in results])
    row("declared base: + multiple_scattering", "+".join(results[0].base.effects),
        [region_rmse(r.wavelength_nm, *_residuals_of(r, r.base)) for r in results])
    for k in range(1, n_steps + 1):
        fits, added = [], Counter()
        for r, stages in zip(results, per_leaf_stages):
            index = min(k + 1, len(stages) - 1)
            fits.append(region_rmse(r.wavelength_nm, *_residuals_of(r, stages[index][1])))
            if len(stages) > k + 1:
                added[stages[k + 1][0]] += 1
        text = ", ".join(f"+{e} ({n} leaves)" for e, n in added.most_common()) or "nothing added"
        row(f"after loop step {k}", text, fits)
    finals = Counter("+".join(r.loop.added) or "(nothing)" for r in results)
    row("final", "; ".join(f"{e} ({n})" for e, n in finals.most_common()),
        [region_rmse(r.wavelength_nm, *_residuals_of(r, r.loop.final)) for r in results])
    anchored = [r for r in results if r.anchor is not None]
    if anchored:
        row("PROSPECT-D anchor", "N, Cab, Car, Cbrown, Cw, Cm, Anth",
            [region_rmse(r.wavelength_nm, *_residuals_of(r, r.anchor)) for r in anchored])
    return header, rows


def step_rows(results: Sequence[LeafLoop]) -> tuple[list[str], list[list]]:
    """Every candidate scored at every step of every leaf: the evidence."""
    header = ["leaf", "step", "current", "candidate", "delta_bic", "cv_rmse", "cv_gain", "explained_fraction",
              "accepted", "rmse_R_after", "rmse_T_after"]
    rows = []
    for r in results:
        rows.append([r.leaf.sample_id, 0, "+".join(r.baseline.effects), "multiple_scattering",
                     r.multiple_scattering_delta_bic(), float("nan"), float("nan"), float("nan"),
                     "declared", r.base.rmse_r, r.base.rmse_t])
        for k, step in enumerate(r.loop.steps, start=1):
            for s in step.scores:
                e = s.effects[-1]
                rows.append([r.leaf.sample_id, k, "+".join(step.current), e, s.delta_bic, s.cv_rmse, s.cv_gain,
                             step.diagnosis.explained.get(e, float("nan")), "yes" if step.accepted == e else "no",
                             s.fit.rmse_r, s.fit.rmse_t])
    return header, rows


def effect_rows(results: Sequence[LeafLoop], candidates: Sequence[str]) -> tuple[list[str], list[list]]:
    """Per effect: leaves that added it, and median evidence and RMSE change when it was added."""
    header = ["effect", "leaves_added", "leaves_scored", "median_step", "median_delta_bic_accepted",
              "median_cv_gain_accepted", "median_delta_bic_all", "median_cv_gain_cross_validated",
              "median_rmse_R_before", "median_rmse_R_after", "median_rmse_T_before", "median_rmse_T_after"]
    rows = []
    ms = [r.multiple_scattering_delta_bic() for r in results]
    rows.append(["multiple_scattering (declared)", len(results), len(results), 0, float(np.median(ms)),
                 float("nan"), float(np.median(ms)), float("nan"),
                 float(np.median([r.baseline.rmse_r for r in results])), float(np.median([r.base.rmse_r for r in results])),
                 float(np.median([r.baseline.rmse_t for r in results])), float(np.median([r.base.rmse_t for r in results]))])
    for e in candidates:
        acc, every, steps, before, after = [], [], [], [], []
        for r in results:
            stages = r.stages()
            for k, step in enumerate(r.loop.steps, start=1):
                for s in step.scores:
                    if s.effects[-1] != e:
                        continue
                    every.append((s.delta_bic, s.cv_gain))
                    if step.accepted == e:
                        acc.append((s.delta_bic, s.cv_gain))
                        steps.append(k)
                        before.append(stages[k][1])
                        after.append(s.fit)
        med = lambda xs: float(np.nanmedian(xs)) if np.isfinite(xs).any() else float("nan")  # noqa: E731
        scored = sum(any(s.effects[-1] == e for st in r.loop.steps for s in st.scores) for r in results)
        rows.append([e, len(acc), scored, med(steps), med([a[0] for a in acc]), med([a[1] for a in acc]),
                     med([a[0] for a in every]), med([a[1] for a in every]),
                     med([f.rmse_r for f in before]), med([f.rmse_r for f in after]),
                     med([f.rmse_t for f in before]), med([f.rmse_t for f in after])])
    return header, rows


def retrieval_rows(results: Sequence[LeafLoop]) -> tuple[list[str], list[list]]:
    """RMSE, bias, R^2 (1 - SS_res/SS_tot) and squared correlation against ANGERS metadata."""
    header = ["quantity", "unit", "model", "n", "rmse", "bias", "r2", "r2_corr"]
    rows = []
    for q, (_, _, column, unit) in QUANTITIES.items():
        truth = [r.leaf.truth.get(q) for r in results]
        truth = np.array([np.nan if v is None else v for v in truth], dtype=float)
        if not np.isfinite(truth).any():
            continue
        models = {"baseline (single scattering)": [_slab_values(r.baseline)[q] for r in results],
                  "declared base (multiple scattering)": [_slab_values(r.base)[q] for r in results],
                  "final (loop)": [_slab_values(r.loop.final)[q] for r in results],
                  "PROSPECT-D anchor": [_anchor_values(r)[q] for r in results]}
        if _any_calibrated(results):
            models[CALIBRATED_MODEL] = [_calibrated_values(r)[q] for r in results]
        grown = np.array([bool(r.loop.added) for r in results])
        if grown.any() and not grown.all():
            final = np.array(models["final (loop)"], dtype=float)
            anchor = np.array(models["PROSPECT-D anchor"], dtype=float)
            models[f"final, {grown.sum()} leaves where the loop added effects"] = np.where(grown, final, np.nan)
            models[f"PROSPECT-D, the same {grown.sum()} leaves"] = np.where(grown, anchor, np.nan)
            models[f"final (= declared base), {(~grown).sum()} leaves where it added nothing"] = np.where(
                ~grown, final, np.nan)
        for model, est in models.items():
            s = retrieval_summary(est, truth)
            if s["n"] == 0:
                continue
            rows.append([q, unit, model, s["n"], s["rmse"], s["bias"], s["r2"], s["r2_corr"]])
    return header, rows


def leaf_rows(results: Sequence[LeafLoop]) -> tuple[list[str], list[list]]:
    """One row per leaf: effects added, RMSE of each model, retrieved values, time.

    The measured biochemistry stays in the dataset's own metadata (join on ``leaf``):
    the project does not copy data it reads from ../shared."""
    header = ["leaf", "points", "added", "rmse_R_baseline", "rmse_T_baseline", "rmse_R_base", "rmse_T_base",
              "rmse_R_final", "rmse_T_final", "rmse_R_anchor", "rmse_T_anchor"]
    calibrated = _any_calibrated(results)
    for q in QUANTITIES:
        header += [f"{q}_baseline", f"{q}_final", f"{q}_anchor"] + ([f"{q}_calibrated"] if calibrated else [])
    header += ["base_lag1", "base_n_effective", "n_effective_floor", "verdict", "noise_ratio", "noise_rms",
               "noise_source", "residual_where", "final_params", "branches", "seconds"]
    rows = []
    for r in results:
        a = r.anchor
        row = [r.leaf.sample_id, r.wavelength_nm.size, "+".join(r.loop.added) or "-",
               r.baseline.rmse_r, r.baseline.rmse_t, r.base.rmse_r, r.base.rmse_t,
               r.loop.final.rmse_r, r.loop.final.rmse_t,
               a.rmse_r if a else float("nan"), a.rmse_t if a else float("nan")]
        b, f, an = _slab_values(r.baseline), _slab_values(r.loop.final), _anchor_values(r)
        c = _calibrated_values(r)
        for q in QUANTITIES:
            row += [b[q], f[q], an[q]] + ([c[q]] if calibrated else [])
        params = {**{k: round(v, 6) for k, v in r.loop.final.leaf.as_dict().items()},
                  **{k: round(v, 4) for k, v in r.loop.final.effect_params.items()}}
        v = r.loop.verdict
        row += [lag1_autocorrelation(r.base), effective_points(r.base, r.correlation_length_nm),
                float(r.base.n_params + 2), v.label, v.ratio, v.noise_rms, v.noise_source, v.where or "-",
                " ".join(f"{k}={v:g}" for k, v in params.items()), r.loop.branch_summary(), r.seconds]
        rows.append(row)
    return header, rows


def tables(results: Sequence[LeafLoop], config: LoopConfig) -> dict[str, tuple[list[str], list[list]]]:
    """File name -> (header, rows) of every CSV table of the report."""
    out = {"before_after.csv": before_after_rows(results), "effects.csv": effect_rows(results, config.candidates),
           "steps.csv": step_rows(results), "leaves.csv": leaf_rows(results),
           "residual_quantiles.csv": residual_quantile_rows(results)}
    header, rows = retrieval_rows(results)
    if rows:
        out["retrieval.csv"] = (header, rows)
    return out


def _comparison_sentences(results: Sequence[LeafLoop]) -> list[str]:
    """Where the final slab model does not match or beat the anchor, from the numbers."""
    anchored = [r for r in results if r.anchor is not None]
    if not anchored:
        return ["PROSPECT-D was not run (--no-anchor): no comparison."]
    worse = []
    final = [region_rmse(r.wavelength_nm, *_residuals_of(r, r.loop.final)) for r in anchored]
    anchor = [region_rmse(r.wavelength_nm, *_residuals_of(r, r.anchor)) for r in anchored]
    for name in ["all", *REGIONS]:
        for k, q in enumerate("RT"):
            f = float(np.median([d[name][k] for d in final]))
            a = float(np.median([d[name][k] for d in anchor]))
            if f > a:
                worse.append(f"spectral RMSE of {q} in {name} ({f:.4f} vs {a:.4f})")
    header, rows = retrieval_rows(anchored)
    by = {(row[0], row[2]): row for row in rows}
    for q in QUANTITIES:
        f, a = by.get((q, "final (loop)")), by.get((q, "PROSPECT-D anchor"))
        if f and a and f[4] > a[4]:
            worse.append(f"{q} retrieval (RMSE {f[4]:.3g} vs {a[4]:.3g}, R^2 {f[6]:.2f} vs {a[6]:.2f})")
    calibrated = []
    for q in QUANTITIES:
        c, a = by.get((q, CALIBRATED_MODEL)), by.get((q, "PROSPECT-D anchor"))
        if c and a:
            calibrated.append(f"{q} RMSE {c[4]:.3g} vs {a[4]:.3g} ({'no worse' if c[4] <= a[4] else 'worse'})")
    calibrated_line = ([f"Retrieved with the {CALIBRATED_MODEL} instead (row `{CALIBRATED_MODEL}`), against "
                        "PROSPECT-D: " + "; ".join(calibrated) + "."] if calibrated else [])
    idle = [r for r in anchored if not r.loop.added]
    split = []
    if idle and len(idle) < len(anchored):
        split = [
            f"Part of the gap is the loop's, not the slab's: on the {len(idle)} leaves where the loop added "
            "nothing, the final model is the declared base (no surface, one layer), whose retrievals are "
            "biased (see the rows by subset in the retrieval table); on the leaves where it added effects the "
            "slab's numbers are the ones to compare with PROSPECT-D."]
    if not worse:
        return ["On these leaves the final slab model matches or beats PROSPECT-D on every spectral-RMSE "
                "figure and every retrieval RMSE in the tables above.", *calibrated_line]
    return [
        "The final slab model does not match or beat PROSPECT-D in: " + "; ".join(worse) + ".",
        *calibrated_line,
        "Why (what the models differ in; the numbers above do not separate these causes): the specific "
        "absorption coefficients K_i used by both were calibrated by Feret et al. (2017) *inside* PROSPECT's "
        "plate model (N plates, alpha = 40 deg), on leaves including ANGERS, so a different transport model "
        "inherits coefficients tuned to another path-length distribution; the slab's scattering is one "
        "depth with a power law in wavelength and a fixed g = 0.5, while PROSPECT's comes from the refractive "
        "index n(lambda) and N, so in the SWIR, where water and dry matter absorb and the photon path length "
        "sets the depth of the bands, the slab trades scattering against EWT and LMA; and the loop's "
        "effects add reflection at the faces and a vertical asymmetry, not the intercellular air-cell "
        "interfaces that PROSPECT's N stands for.",
        *split,
    ]


def _regions_text(config: LoopConfig) -> str:
    """The regions as the report's points see them, e.g. "VIS 400-700, red edge 700-760, ... nm"."""
    parts = [f"{name.replace('_', ' ')} {max(lo, config.wl_min):g}-{min(hi, config.wl_max):g}"
             for name, (lo, hi) in REGIONS.items() if lo < config.wl_max and hi > config.wl_min]
    return ", ".join(parts) + " nm"


def nothing_added_sentences(results: Sequence[LeafLoop], config: LoopConfig) -> list[str]:
    """Why the loop added nothing on some leaves, from the evidence of their first step."""
    idle = [r for r in results if not r.loop.added and r.loop.steps]
    if not idle:
        return []
    best = [min(r.loop.steps[0].scores, key=lambda s: s.delta_bic) for r in idle]
    bic_ok = sum(b.delta_bic < -config.bic_threshold for b in best)
    cv_ok = sum(b.cv_gain > config.cv_min_gain for b in best)
    length = None if config.model == "fixed-g" else CORRELATION_LENGTH_NM
    n_eff = np.median([effective_points(b.fit, length) for b in best])
    return [
        f"On {len(idle)} of {len(results)} leaves the loop added nothing.  The best candidate of each such leaf "
        f"(lowest BIC) had median delta-BIC {np.median([b.delta_bic for b in best]):.1f} ({bic_ok} of {len(idle)} "
        f"below -{config.bic_threshold:g}), with a median effective number of points of {n_eff:.0f} "
        f"({_effective_n_text(config)}), and median CV gain {np.median([b.cv_gain for b in best]):.2f} "
        f"({cv_ok} of {len(idle)} above {config.cv_min_gain:g}); every score is in `steps.csv`.",
        "",
    ]


def markdown(results: Sequence[LeafLoop], config: LoopConfig, tabs: Mapping[str, tuple], *, source: str,
             command: str, outputs: Sequence[str], wall_seconds: float, workers: int) -> str:
    """The report.md text."""
    n = len(results)
    anchored = sum(r.anchor is not None for r in results)
    points = sorted({r.wavelength_nm.size for r in results})
    per_leaf = np.median([r.seconds for r in results])
    loop_s = np.median([r.loop.seconds for r in results])
    anchor_s = np.median([r.anchor.seconds for r in results if r.anchor is not None]) if anchored else float("nan")
    added = Counter("+".join(r.loop.added) or "(nothing)" for r in results)
    lines = [
        "# Closed loop on measured leaves",
        "",
        f"{n} leaves from {source}.  Wavelengths {config.wl_min:g}-{config.wl_max:g} nm every "
        f"{config.step_nm:g} nm ({', '.join(map(str, points))} points per leaf, R and T each; `--step`).",
        "",
        "Same settings for every leaf (no per-dataset tuning): baseline = single-scattering slab seen by an "
        f"integrating sphere; the loop starts from the declared base `{' + '.join(base_effects(config.model))}` "
        f"and may add {', '.join(config.candidates)}; an effect is accepted when it lowers the BIC (with the "
        f"effective n {_effective_n_text(config)}) by more than {config.bic_threshold:g} and lowers the blocked-CV "
        f"RMSE ({config.cv_blocks} folds of 25 nm blocks) by more than {config.cv_min_gain:.0%}; the lowest "
        f"BIC among those wins; at most {config.max_steps} steps; {_stop_text(config)}.  "
        "Biochemistry free in every fit: Cab, Car, Anth, Cbrown, EWT, LMA, scattering depth "
        "and its exponent; "
        + ("g = 0.5, PROSPECT-D's refractive index and thickness fixed (model fixed-g).  Multiple "
           if config.model == "fixed-g" else
           "g (0-0.95) and the surface's refractive-index scale fitted too, thickness fixed (model free-g).  "
           "Multiple ")
        + ("scattering of the slabs: POV-Ray's successive orders with an integrating sphere's detector, rendered "
           "once on 16 x 12 slabs and interpolated (`harness.render.slab_table.RenderedSlabTable`; diffuse-incidence fluxes "
           "for the interfaces and the two layers by adding-doubling)." if config.engine == "povray" else
           "scattering of the slabs: adding-doubling (iadpython), tabulated."),
        "",
        f"Rerun: `{command}`",
        "",
        f"Time: {wall_seconds:.0f} s wall for the run ({workers} worker process{'es' if workers > 1 else ''}); "
        f"per leaf median {per_leaf:.1f} s (the loop {loop_s:.1f} s, the PROSPECT-D anchor {anchor_s:.2f} s).",
        "",
        "## Effects chosen",
        "",
        "Final effect sets (loop additions to the declared base), leaves: "
        + "; ".join(f"{e}: {k}" for e, k in added.most_common()) + ".",
        "",
        "Evidence per effect (delta-BIC < 0 favours the effect; CV gain = 1 - CV RMSE with / without; "
        "medians over the leaves where it was accepted, and over every time it was scored); `steps.csv` has "
        "every candidate at every step of every leaf.  The multiple-scattering row is declared, not selected: "
        "its delta-BIC is against the baseline and it has no CV score.",
        "",
        markdown_table(*tabs["effects.csv"]),
        *nothing_added_sentences(results, config),
        "## Error before and after",
        "",
        f"Median over leaves of the per-leaf RMSE (reflectance units), overall and by region "
        f"({_regions_text(config)}), R and T apart.  Rows: the baseline, the declared "
        "base, after each loop step (leaves whose loop stopped earlier keep their last model), final, and "
        "the PROSPECT-D anchor on the same points.",
        "",
        markdown_table(*tabs["before_after.csv"]),
    ]
    if "retrieval.csv" in tabs:
        lines += [
            "## Retrieved biochemistry against ANGERS metadata",
            "",
            "Cab = leaf_chltot_per_area, Car = leaf_cartot_per_area (ug/cm2), EWT = leaf_water_thickness, "
            "LMA = leaf_mass_per_area (g/cm2).  r2 = 1 - SS_res/SS_tot (can be negative: a biased estimate), "
            "r2_corr = squared Pearson correlation.  Before = baseline and declared base; after = final.",
            *([f"Row `{CALIBRATED_MODEL}`: each leaf fitted again with the two-layer slab and the package's "
               "calibrated coefficients (`harness.loop.calibration.fit_calibrated`, `--calibrated-retrieval`; "
               "LMA from a refit on 1700-2400 nm; the model that beat PROSPECT-D's whole-spectrum inversion on "
               "all four quantities of held-out ANGERS species, `results/retrieval-species-cv/`).  Its "
               "coefficients were calibrated on all 226 ANGERS leaves: "
               "on ANGERS leaves this row is not held out."]
              if _any_calibrated(results) else []),
            "",
            markdown_table(*tabs["retrieval.csv"]),
        ]
    else:
        lines += ["## Retrieved biochemistry", "", "No measured biochemistry in the inputs (no ANGERS metadata): "
                  "retrieval not scored; the retrieved values are in `leaves.csv`.", ""]
    lines += ["## Slab model against the PROSPECT-D anchor", "", *(s + "\n" for s in _comparison_sentences(results))]
    lines += _verdict_lines(results)
    lines += [
        "## Files",
        "",
        "`before_after.csv`, `effects.csv`, `steps.csv`, `leaves.csv`"
        + (", `retrieval.csv`" if "retrieval.csv" in tabs else "")
        + ", `residual_quantiles.csv`: the tables; `residuals.png`: median and interquartile residual spectra "
        "(model - measured) before and after, by spectral region; `residual_quantiles.csv` holds what it draws; "
        "`retrieval.png`: retrieved against measured; `manifest.json`: software, inputs, the rerun command; "
        "`index.html`: all of it on one page.  All outputs: " + ", ".join(f"`{o}`" for o in outputs) + ".",
        "",
    ]
    return "\n".join(lines)


def _stop_text(config: LoopConfig) -> str:
    """When the search for effects stops (as :func:`harness.loop.runner.analyse_leaf` sets it up)."""
    if config.model == "fixed-g":
        return "the loop stops as soon as a fit is explained within the noise"
    text = ("the search goes on while a candidate passes its tests, whatever the noise ratio (an instrument's "
            "bandpass can leave as little as 1.03 x the noise)")
    if "plate_stack" in config.candidates:
        text += (f"; where the slab's effects leave more than {STRUCTURE_RATIO:g} x the noise, the pile of plates "
                 "is tried as a second structure and the lower BIC wins")
    return text


def _effective_n_text(config: LoopConfig) -> str:
    if config.model == "fixed-g":
        return "from the lag-1 autocorrelation of the candidate's residuals"
    return f"one point per {CORRELATION_LENGTH_NM:g} nm of R and T"


def _verdict_lines(results: Sequence[LeafLoop]) -> list[str]:
    """The verdict section: how many leaves the final model explains within their noise."""
    verdicts = [r.loop.verdict for r in results]
    explained = sum(v.explained for v in verdicts)
    sources = Counter(v.noise_source for v in verdicts)
    where = Counter(v.where.split(",")[0] for v in verdicts if not v.explained)
    lines = [
        "## Verdict",
        "",
        f"Final fit against the measurement noise (`harness.loop.verdict`: noise-normalised residual RMS, "
        f"'{EXPLAINED}' up to {VERDICT_RATIO:g}): {explained} of {len(verdicts)} leaves {EXPLAINED}, "
        f"{len(verdicts) - explained} '{UNEXPLAINED}'; median ratio "
        f"{np.median([v.ratio for v in verdicts]):.2f}, median noise RMS {np.median([v.noise_rms for v in verdicts]):.4f} "
        f"(noise from: {', '.join(f'{k} {n}' for k, n in sources.most_common())}; `harness.loop.noise`).",
    ]
    if where:
        lines[-1] += "  Where the unexplained residual is largest: " + ", ".join(
            f"{k} {n}" for k, n in where.most_common()) + " (per leaf in `leaves.csv`, `residual_where`)."
    return lines + [""]


# --------------------------------------------------------------------------- figures

#: The residual summary's models: (label, the fit of a leaf, colour); the anchor only where every leaf has one.
_RESIDUAL_MODELS = (("baseline (single scattering)", lambda r: r.baseline, "tab:gray"),
                    ("declared base (multiple scattering)", lambda r: r.base, "tab:blue"),
                    ("final (loop)", lambda r: r.loop.final, "tab:red"),
                    ("PROSPECT-D anchor", lambda r: r.anchor, "tab:green"))
#: Columns of ``residual_quantiles.csv``.
RESIDUAL_COLUMNS = ["model", "quantity", "wavelength_nm", "leaves", "q25", "median", "q75"]


def residual_quantile_rows(results: Sequence[LeafLoop]) -> tuple[list[str], list[list]]:
    """Per model, R and T and wavelength: the leaves' quartiles of the residual (model - measured).

    Each leaf counts at the wavelengths it was fitted at; the grid is every
    wavelength of any leaf, so leaves with a few points left out (a gap in the
    measurement) still count everywhere else.  The PROSPECT-D anchor is a model
    only where every leaf has one.  This is what ``residuals.png`` draws, stored
    so that the figure can be redrawn without the per-leaf spectra.

    Returns
    -------
    (header, rows)
        :data:`RESIDUAL_COLUMNS`; ``leaves`` = how many leaves have the wavelength; quartiles in
        reflectance units.
    """
    grid = np.unique(np.concatenate([r.wavelength_nm for r in results]))
    rows = []
    for label, get, _ in _RESIDUAL_MODELS:
        if label == "PROSPECT-D anchor" and not all(r.anchor is not None for r in results):
            continue
        for k, q in enumerate("RT"):
            res = np.full((len(results), grid.size), np.nan)
            for i, r in enumerate(results):
                res[i, np.searchsorted(grid, r.wavelength_nm)] = _residuals_of(r, get(r))[k]
            n = np.isfinite(res).sum(axis=0)
            with np.errstate(all="ignore"):
                lo, med, hi = (np.nanpercentile(res[:, n > 0], p, axis=0) for p in (25, 50, 75))
            for j, (w, count) in enumerate(zip(grid[n > 0], n[n > 0])):
                rows.append([label, q, float(w), int(count), float(lo[j]), float(med[j]), float(hi[j])])
    return RESIDUAL_COLUMNS, rows


def read_residual_quantiles(path) -> tuple[list[str], list[list]]:
    """``residual_quantiles.csv`` back as ``(header, rows)`` of :func:`residual_quantile_rows` (numbers as floats)."""
    import csv

    with Path(path).open(newline="") as stream:
        reader = csv.reader(stream)
        header = next(reader, None)
        if header != RESIDUAL_COLUMNS:
            raise ValueError(f"{path}: expected columns {RESIDUAL_COLUMNS}, got {header}")
        rows = [[m, q, float(w), int(n), float(a), float(b), float(c)] for m, q, w, n, a, b, c in reader]
    return header, rows


def residuals_figure(table: tuple[list[str], list[list]], leaves: int):
    """``residuals.png`` from :func:`residual_quantile_rows`: per model the median residual and its
    interquartile band, R above T, the spectral regions (:data:`REGIONS`) shaded and named.

    Parameters
    ----------
    table : (header, rows)
        The residual summary.
    leaves : int
        Leaves summarised, for the titles.
    """
    plt = pyplot()
    _, rows = table
    colours = {label: colour for label, _, colour in _RESIDUAL_MODELS}
    fig, axes = plt.subplots(2, 1, figsize=(10, 7.5), sharex=True, constrained_layout=True)
    for q, ax in zip("RT", axes):
        for k, (name, (lo_nm, hi_nm)) in enumerate(REGIONS.items()):
            ax.axvspan(lo_nm, hi_nm, color="0.93" if k % 2 else "0.97", lw=0, zorder=0)
            ax.text((lo_nm + hi_nm) / 2, 0.98, name.replace("_", " "), transform=ax.get_xaxis_transform(),
                    ha="center", va="top", fontsize=8, color="0.3")
        spread = []
        for label in colours:
            sel = [row for row in rows if row[0] == label and row[1] == q]
            if not sel:
                continue
            w, lo, med, hi = (np.array([row[c] for row in sel]) for c in (2, 4, 5, 6))
            ax.fill_between(w, lo, hi, color=colours[label], alpha=0.2, lw=0)
            ax.plot(w, med, color=colours[label], lw=1.2, label=label)
            if label != "baseline (single scattering)":  # the baseline is far off; the limits follow the rest
                spread.append(np.abs(np.concatenate([lo, hi])))
        ax.axhline(0, color="k", lw=0.6)
        lim = max(float(np.nanpercentile(np.concatenate(spread), 99)) * 1.3, 0.01) if spread else 0.1
        ax.set_ylim(-lim, lim)
        ax.set_xlim(min(row[2] for row in rows), max(row[2] for row in rows))
        ax.set_ylabel(f"{q}: model - measured")
        ax.set_title(f"{'reflectance' if q == 'R' else 'transmittance'} residuals, {leaves} leaves: median "
                     "(line) and interquartile range (band) per wavelength", fontsize=9)
    axes[0].legend(fontsize=8, ncol=2, loc="lower left")
    axes[1].set_xlabel("wavelength (nm)")
    return fig


def retrieval_figure(truth: Mapping[str, np.ndarray], estimates: Mapping[str, Mapping[str, np.ndarray]]):
    """``retrieval.png``: retrieved against measured, one panel per quantity, units on both axes.

    Parameters
    ----------
    truth : mapping
        Quantity (:data:`harness.loop.runner.QUANTITIES` key) -> measured value per leaf (NaN: none).
    estimates : mapping
        Series label (``"baseline"``, ``"final (loop)"``, ``"PROSPECT-D"``) -> quantity -> retrieved per leaf.
    """
    plt = pyplot()
    style = {"baseline": ("tab:gray", "x"), "final (loop)": ("tab:red", "o"), "PROSPECT-D": ("tab:green", "^")}
    names = list(truth)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4.4), constrained_layout=True, squeeze=False)
    for ax, q in zip(axes[0], names):
        unit = QUANTITIES[q][3]
        values = [truth[q]]
        for label, est in estimates.items():
            est = np.asarray(est[q], dtype=float)
            s = retrieval_summary(est, truth[q])
            if s["n"] == 0:
                continue
            colour, marker = style.get(label, ("tab:purple", "s"))
            ax.scatter(truth[q], est, s=14, color=colour, marker=marker, alpha=0.75,
                       label=f"{label}: RMSE {s['rmse']:.3g} {unit}, R2 {s['r2']:.2f}")
            values.append(est)
        v = np.concatenate(values)
        v = v[np.isfinite(v)]
        lo, hi = float(v.min()), float(np.percentile(v, 99.5))
        ax.plot([lo, hi], [lo, hi], "k:", lw=0.8)
        ax.set_xlim(lo, hi * 1.05)
        ax.set_ylim(lo, hi * 1.05)
        ax.set_xlabel(f"measured {q} ({unit})\nANGERS {QUANTITIES[q][2]}", fontsize=8)
        ax.set_ylabel(f"retrieved {q} ({unit})")
        ax.legend(fontsize=7)
    return fig


def figures(results: Sequence[LeafLoop], residual_table: tuple[list[str], list[list]] | None = None) -> dict[str, object]:
    """File name -> matplotlib Figure: residual spectra before/after, retrieval scatter plots.

    ``residual_table``: :func:`residual_quantile_rows` of ``results``, where the caller already has it.
    """
    out = {"residuals.png": residuals_figure(residual_table or residual_quantile_rows(results), len(results))}
    have_truth = [q for q in QUANTITIES if any(r.leaf.truth.get(q) is not None for r in results)]
    if have_truth:
        truth = {q: np.array([np.nan if r.leaf.truth.get(q) is None else r.leaf.truth[q] for r in results])
                 for q in have_truth}
        estimates = {"baseline": {q: [_slab_values(r.baseline)[q] for r in results] for q in have_truth},
                     "final (loop)": {q: [_slab_values(r.loop.final)[q] for r in results] for q in have_truth},
                     "PROSPECT-D": {q: [_anchor_values(r)[q] for r in results] for q in have_truth}}
        out["retrieval.png"] = retrieval_figure(truth, estimates)
    return out


# --------------------------------------------------------------------------- run folder


def write_loop_report(folder, results: Sequence[LeafLoop], config: LoopConfig, *, source: str, argv: list[str],
                      inputs: Sequence[str], wall_seconds: float, workers: int, engine=None,
                      export: bool = True) -> list[str]:
    """The CSV tables, figures, ``report.md``, ``manifest.json`` and ``index.html`` of a loop run into ``folder``.

    Parameters
    ----------
    folder : path
        The run folder (the command line's staging folder).
    results : sequence of LeafLoop
        One per leaf, from :func:`harness.loop.runner.run_leaves`.
    config : LoopConfig
        The settings every leaf was run with.
    source : str
        Where the leaves came from, for the report's first sentence.
    argv : list of str
        The command's arguments (the report's and manifest's rerun line).
    inputs : sequence of str
        The spectra files or the dataset folder read.
    wall_seconds : float
        Wall time of the run, s.
    workers : int
        Worker processes the leaves were fitted on.
    engine : object, optional
        The multiple-scattering slab engine (None: the tabulated adding-doubling).
    export : bool
        Export the leaves the report names as POV-Ray scene folders into ``exports/``
        (:func:`harness.report.export.export_loop_leaves`) and link them from report.md.

    Returns
    -------
    list of str
        The file names written, the manifest and the page (:mod:`harness.report.html`) last.
    """
    folder = Path(folder)
    tabs = tables(results, config)
    outputs = write_tables(folder, tabs)
    outputs += save_figures(folder, figures(results, tabs["residual_quantiles.csv"]))
    exports = export_loop_leaves(folder, results, argv) if export else []
    outputs += (["exports"] if (Path(folder) / "exports").is_dir() else []) + ["report.md", "manifest.json"]
    command = "python -m harness " + " ".join(argv)
    (folder / "report.md").write_text(markdown(results, config, tabs, source=source, command=command,
                                               outputs=outputs, wall_seconds=wall_seconds, workers=workers)
                                      + "".join(line + "\n" for line in exports))
    # the manifest's parameter hash: the final fitted slabs of every leaf
    table = read_prospect_d()
    slabs = [leaf_params(r.loop.final.leaf, table.at(r.wavelength_nm)) for r in results]
    params = LeafParams(*(np.concatenate([getattr(p, k) for p in slabs]) for k in PARAM_COLUMNS))
    manifest = build_manifest(argv, params, MediaQuality(), ForwardResult(np.zeros(0), np.zeros(0)), outputs)
    engine_note = (f"multiple scattering from {engine!r}: POV-Ray renders (forward(..., scattering='multiple', "
                   "detector='hemispherical')) tabulated, diffuse-incidence fluxes by adding-doubling"
                   if engine is not None else "multiple scattering from the tabulated adding-doubling")
    manifest.update(
        note=f"{engine_note}; single scattering (the baseline) in closed form; parameter hash = the final "
        "fitted slabs",
        loop_config=asdict(config), source=source, leaves=[r.leaf.sample_id for r in results],
        inputs=list(inputs), wall_seconds=round(wall_seconds, 1), jobs=workers,
        packages_loop=package_versions(("prosail", "iadpython")),
    )
    write_manifest(folder / "manifest.json", manifest)
    write_index_html(folder)
    return outputs + ["index.html"]
