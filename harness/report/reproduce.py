"""The report of a reproduction (:mod:`harness.fit.reproduce`): CSV tables, Figures 3-6, surface figures, summary.

:func:`tables` gives the CSV rows, :func:`figures` the matplotlib figures of the
paper (Riihiaho et al. 2022, Figures 3-6), :func:`write_surface_figures` the
pyvista views of the parameter surfaces, :func:`summary` the markdown, and
:func:`write_reproduction` writes them all with the manifest into a run folder.

References
----------
R. A. Riihiaho, T. Rossi, I. Pölönen (2022).  HyperBlend: simulating spectral
reflectance and transmittance of leaf tissue with Blender.  ISPRS Annals of the
Photogrammetry, Remote Sensing and Spatial Information Sciences V-3-2022.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.fit.inversion import CONVERGED
from harness.fit.reproduce import ModelRun, Reproduction, TargetSet
from harness.fit.surfaces import PREDICTION_REPEATS
from harness.model.params import PARAM_COLUMNS, LeafParams
from harness.render.forward import ForwardResult
from harness.render.hyperblend_profile import PROFILE_SLABS, effect_rows as profile_effect_rows
from harness.report.figures import pyplot, save_figures
from harness.report.html import write_index_html
from harness.report.manifest import build_manifest, package_versions, run_record, write_manifest
from harness.report.surfaces import plot_surface
from harness.report.tables import markdown_lines, write_tables

__all__ = ["PAPER", "cache_sentence", "comparison_rows", "degeneracy_rows", "figures", "fit_rows", "leaf_rmse_rows",
           "profile_lines", "rmse_rows", "starting_guess_rows", "summary", "surface_function_rows", "table_check_rows",
           "tables", "write_reproduction", "write_surface_figures"]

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
             "(nadir rays, point sun, no world light, ideal whites):", ""]
    rows = [[e.label, *(v for rel in (e.relative_r, e.relative_t)
                        for v in (np.nanmedian(rel), f"{np.nanmin(rel):+.1%} to {np.nanmax(rel):+.1%}"))]
            for e in profile[1:]]
    lines += markdown_lines(["settings", "median dR / R", "range", "median dT / T", "range"], rows,
                            formats=[None, "{:+.1%}", None, "{:+.1%}", None])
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
              "predict_s", "total_s", "evaluations", "forward_calls", "parameters_s", "speedup_vs_optimisation",
              "parameter_speedup_vs_optimisation", "error_ratio_vs_optimisation"]
    rows = []
    for run in rep.runs:
        if run.comparison is None:
            continue
        base = run.comparison.score("optimisation (grid start)")
        base_error = max(np.hypot(base.rmse_r, base.rmse_t), 1e-12)
        for sc in run.comparison.scores:
            rows.append([run.scattering, run.parameterisation.name, sc.method, sc.targets, sc.rmse_r, sc.rmse_t,
                         sc.max_error, sc.within_tol, sc.predict_s, sc.total_s, sc.evaluations, sc.forward_calls,
                         sc.parameters_s, sc.total_speedup(base), sc.speedup(base),
                         np.hypot(sc.rmse_r, sc.rmse_t) / base_error])
    return header, rows


def write_surface_figures(rep: Reproduction, folder: Path, window_size=(1024, 768)) -> list[str]:
    """pyvista PNG and HTML of every parameter surface into ``folder`` (the caller's run folder); the names."""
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


def _run_panels(plt, runs, height: float, ylabel: str, title: str):
    """A figure with one panel per run, side by side on a shared y axis, titled and labelled: (fig, axes)."""
    fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), height), constrained_layout=True, squeeze=False,
                             sharey=True)
    for run, ax in zip(runs, axes[0]):
        ax.set_title(run.label)
        ax.set_xlabel("wavelength (nm)")
    axes[0, 0].set_ylabel(ylabel)
    fig.suptitle(title)
    return fig, axes[0]


def figures(rep: Reproduction) -> dict[str, object]:
    """PNG name -> matplotlib Figure: Figures 3-6 per parameterisation, scattering models side by side."""
    plt = pyplot()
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
        fig, axes = _run_panels(plt, runs, 4, "reflectance / transmittance factor",
                                f"Measured and simulated R, T: mean and std over {rep.targets.shape[0]} leaves "
                                "(Figure 4)")
        for run, ax in zip(runs, axes):
            for meas, sim, label, colour in ((rep.targets.reflectance, run.sim_r, "R", "C0"),
                                             (rep.targets.transmittance, run.sim_t, "T", "C3")):
                m, s = np.nanmean(meas, 0), np.nanstd(meas, 0)
                ax.plot(wl, m, color=colour, lw=1.2, label=f"{label} measured mean")
                ax.fill_between(wl, m - s, m + s, color=colour, alpha=0.2, lw=0)
                m2, s2 = np.nanmean(sim, 0), np.nanstd(sim, 0)
                ax.plot(wl, m2, "--", color="k" if label == "R" else "0.4", lw=1.0, label=f"{label} simulated mean")
                ax.plot(wl, m2 - s2, ":", color="k" if label == "R" else "0.4", lw=0.7)
                ax.plot(wl, m2 + s2, ":", color="k" if label == "R" else "0.4", lw=0.7)
        axes[0].legend(fontsize=7)
        out[f"fig4_mean_std_{name}.png"] = fig

        # Figure 5: wavelength-wise errors
        fig, axes = _run_panels(plt, runs, 3.6, "absolute error",
                                "Wavelength-wise error, mean and std over leaves (Figure 5)")
        for run, ax in zip(runs, axes):
            for err, label, colour in ((run.per_leaf(run.fit.error_r), "R", "C0"),
                                       (run.per_leaf(run.fit.error_t), "T", "C3")):
                e = np.abs(err)
                m, s = np.nanmean(e, 0), np.nanstd(e, 0)
                ax.plot(wl, m, color=colour, lw=1.0, label=f"|{label}sim - {label}meas| mean")
                ax.fill_between(wl, np.maximum(m - s, 1e-7), m + s, color=colour, alpha=0.2, lw=0)
            ax.axhline(rep.config.tol, color="k", ls=":", lw=0.8, label=f"tolerance {rep.config.tol:g}")
            ax.set_yscale("log")
            ax.set_ylim(1e-6, 1)
        axes[0].legend(fontsize=7)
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
        f"(HyperBlend's cameras){'' if cfg.detector == 'nadir' else f'; multiple scattering: {cfg.detector}'}."
        + ("  Single scattering searched on its closed form and corrected by renders (output space mapping); "
           "every reported R and T is a render's."
           if cfg.search == "closed-form" and "single" in cfg.scattering else ""),
        "",
    ]
    paper = [f"paper (Blender, {PAPER['leaves']} birch leaves)", "hyperblend", PAPER["rmse_r"], PAPER["rmse_t"], "",
             f"~{PAPER['minutes_per_leaf'] * 60:.0f} ({PAPER['machine']})", f"~{PAPER['evaluations_per_wavelength']}",
             "one per evaluation", "1"]
    shown = ["scattering", "parameterisation", "rmse_r", "rmse_t", "converged_fraction", "wall_s_per_leaf",
             "evaluations_per_wavelength", "forward_calls", "renders_per_iteration"]
    lines += markdown_lines(
        ["scattering", "parameters", "RMSE R", "RMSE T", "converged", "wall s / leaf", "evaluations / wavelength",
         "forward calls", "renders / iteration"],
        [paper, *([row[col[h]] for h in shown] for row in rows),
         *([scattering, "-", "not available", *[""] * 6] for scattering in rep.unavailable)],
        formats=[None, None, "{:.4f}", "{:.4f}", "{:.1%}", "{:.2f}", "{:.1f}", None, "{:.1f}"])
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
                  f"{c.max_error[1]:.4f}).  The table (read from the rendered orders of its conservative slabs, every "
                  f"albedo without a render of its own; {run.table_seconds:.0f} s to build here, shared by all "
                  "leaves and both parameterisations) is not in the wall time per leaf above."]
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
            "(`surface_functions.csv`) and a linear lookup table on their triangulation were built from them.  "
            "The inverse table (`harness.fit.inverse_table`) is built instead from branches of fixed g whose nodes "
            "Newton's method puts on a cheap model of the same physics (the closed form for single scattering, "
            "the rendered table for multiple), each cell keeping the branch that lands nearest its centre.  "
            f"All were compared on {cfg.comparison_targets} reachable targets inside the lookup table's hull, "
            "each method's parameters rendered by the run's model.  'To parameters' is the time to the parameters "
            f"(for an optimisation, its whole run; for a fast method, the median of {PREDICTION_REPEATS} predictions "
            "of the batch), "
            "'total' adds the render that turns them into R and T; the speed-ups divide the grid-start "
            "optimisation's time by them, and the error ratio is hypot(RMSE R, RMSE T) over the optimisation's.",
            "",
        ]
        builds = [f"{run.scattering}/{run.parameterisation.name} {run.inverse_table.build_s:.0f} s, "
                  f"{run.inverse_table.evaluations:,} evaluations" for run in rep.runs if run.inverse_table is not None]
        if builds:
            lines += ["Building the inverse tables (once, no render): " + "; ".join(builds) + ".", ""]
        shown = ["scattering", "parameterisation", "method", "rmse_r", "rmse_t", "within_tol", "parameters_s",
                 "total_s", "forward_calls", "parameter_speedup_vs_optimisation", "speedup_vs_optimisation",
                 "error_ratio_vs_optimisation"]
        lines += markdown_lines(
            ["scattering", "parameters", "method", "RMSE R", "RMSE T", "within tol", "to parameters s", "total s",
             "forward calls", "speed-up to parameters", "speed-up, total", "error ratio"],
            [[row[c[h]] for h in shown] for row in rows],
            formats=[None, None, None, "{:.2g}", "{:.2g}", "{:.0%}", "{:.2g}", "{:.2g}", None, "{:.0f}x", "{:.0f}x",
                     "{:.2g}"])
        lines += [
            "",
            "HyperBlend 0.2 reports its fast methods about 200x faster with 2-4x the error.  The surface functions were "
            "designed for Blender's multiple scattering; fitted to the single-scattering surfaces they are a poor "
            "description (see `rmse_on_points`), and interpolation (the table) between neighbouring fits is only as "
            "good as their agreement on one branch of the degenerate solution set.  The inverse table has no such "
            "disagreement: its nodes lie on branches of fixed g.",
        ]
    if outputs:
        lines += ["", "## Files", ""] + [f"* `{name}`" for name in outputs]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- run folder


def write_reproduction(folder, rep: Reproduction, argv: list[str]) -> list[str]:
    """Tables, figures, surface views, ``summary.md``, ``manifest.json`` and ``index.html`` of ``rep`` into ``folder``.

    Parameters
    ----------
    folder : path
        The run folder (the command line's staging folder).
    rep : Reproduction
        What :func:`harness.fit.reproduce.reproduce` returned.
    argv : list of str
        The command's arguments, for the manifest's rerun line.

    Returns
    -------
    list of str
        The file names written, the manifest and the page (:mod:`harness.report.html`) last.
    """
    folder = Path(folder)
    outputs = write_tables(folder, tables(rep))
    outputs += save_figures(folder, figures(rep))
    outputs += write_surface_figures(rep, folder)
    outputs.append("summary.md")
    (folder / "summary.md").write_text(summary(rep, outputs + ["manifest.json"]))
    # the manifest's parameter hash: every fitted slab of every run
    fitted_ok = [np.isfinite(run.fit.x).all(1) for run in rep.runs]
    leaves = [run.parameterisation.to_leaf(run.fit.x[ok]) for run, ok in zip(rep.runs, fitted_ok)]
    params = LeafParams(*(np.concatenate([getattr(p, k) for p in leaves]) for k in PARAM_COLUMNS))
    fitted = ForwardResult(
        np.concatenate([run.fit.reflectance[ok] for run, ok in zip(rep.runs, fitted_ok)]),
        np.concatenate([run.fit.transmittance[ok] for run, ok in zip(rep.runs, fitted_ok)]),
        rep.all_renders(),
    )
    manifest = build_manifest(argv, params, rep.config.quality, fitted, outputs)
    wl = rep.targets.wavelength_nm
    manifest["targets"] = {"description": rep.targets.description, "ids": list(rep.targets.ids),
                           "wavelengths_nm": [float(wl[0]), float(wl[-1]), float(rep.config.step_nm)]}
    manifest["unavailable_scattering"] = rep.unavailable
    manifest["packages"].update(package_versions(("prosail", "pyvista", "vtk", "trame-pyvista")))
    write_manifest(folder / "manifest.json", manifest, run_record(fitted))
    write_index_html(folder)
    return outputs + ["manifest.json", "index.html"]
