"""The report of ``python -m harness crossval``: multiple scattering, POV-Ray against adding-doubling and Cycles.

:func:`write_crossval` writes the run folder: ``crossval.csv`` (every renderer's
R and T per slab), ``summary.md`` (the agreement table, :func:`crossval_summary`),
``crossval.png`` (:func:`plot_crossval`) and ``manifest.json``.
:func:`write_faces_crossval` does the same for slabs with dielectric faces
(``crossval --faces``): ``crossval_faces.csv``, ``summary.md``, ``crossval_faces.png``.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from harness.model.params import LeafParams
from harness.render.forward import ForwardResult
from harness.render.multiple_scattering import OrdersQuality
from harness.report.figures import pyplot, save_figure
from harness.report.html import write_index_html
from harness.report.manifest import build_manifest, package_versions, write_manifest
from harness.report.tables import markdown_lines, write_csv
from harness.validate.cross_validation import (
    AD_TOLERANCE,
    COLUMNS,
    CYCLES_SIGMAS,
    CYCLES_TOLERANCE,
    CrossValidation,
)
from harness.validate.faces_cross_validation import (
    CYCLES_FACES_BUDGET,
    FACES_COLUMNS,
    POV_TOLERANCE,
    FacesCrossValidation,
)

__all__ = ["crossval_summary", "faces_summary", "plot_crossval", "plot_faces_crossval", "write_crossval",
           "write_faces_crossval"]

def write_crossval(folder, cv: CrossValidation, quality: OrdersQuality, argv: list[str],
                   params: LeafParams) -> list[str]:
    """``crossval.csv``, ``summary.md``, ``crossval.png``, ``manifest.json`` and ``index.html`` into ``folder``;
    the names."""
    folder = Path(folder)
    write_csv(folder / "crossval.csv", COLUMNS, [[row[c] for c in COLUMNS] for row in cv.rows()])
    (folder / "summary.md").write_text(crossval_summary(cv, quality))
    plot_crossval(folder / "crossval.png", cv)
    outputs = ["crossval.csv", "summary.md", "crossval.png"]
    empty = ForwardResult(np.zeros(0), np.zeros(0))
    manifest = build_manifest(argv, params, quality.media, empty, outputs)
    manifest.update(orders_quality=asdict(quality), cycles_samples=cv.cycles_samples, cycles_seed=1,
                    renders=cv.renders, packages_crossval=package_versions(("iadpython", "bpy")))
    write_manifest(folder / "manifest.json", manifest)
    write_index_html(folder)
    return outputs + ["manifest.json", "index.html"]


def crossval_summary(cv: CrossValidation, quality: OrdersQuality) -> str:
    """The report: agreement table, worst cases, single-scattering deficit."""
    v = cv.values
    ad = np.abs(cv.ad_error)
    ratio = cv.cycles_error_ratio
    nadir_ok = np.isfinite(v["R_ad_nadir"])
    deficit_r = v["R_pov_multiple"] - v["R_pov_single"]
    deficit_t = v["T_pov_multiple"] - v["T_pov_single"]
    geometric = np.abs(np.stack([v["R_geometric_tail"] - v["R_ad_hemispherical"],
                                 v["T_geometric_tail"] - v["T_ad_hemispherical"]], axis=1))
    worst_ad = int(np.argmax(ad.max(axis=1)))
    worst_cy = int(np.argmax(ratio.max(axis=1)))

    def slab(i):
        return f"tau {v['tau'][i]:.3g}, albedo {v['albedo'][i]:.4g}, g {v['g'][i]:.2g}"

    lines = [
        "# Multiple scattering: POV-Ray against adding-doubling and Blender Cycles",
        "",
        f"{len(cv.params)} slabs (unit thickness), optical thickness {v['tau'].min():.3g}-{v['tau'].max():.3g}, "
        f"albedo {v['albedo'].min():.3g}-{v['albedo'].max():.4g}, g {v['g'].min():.2g}-{v['g'].max():.2g}. "
        f"Successive orders: {quality.streams} streams per hemisphere ({quality.forward_streams} for "
        f"g >= {quality.forward_g}), {quality.depth_nodes} height nodes ({quality.thick_depth_nodes} above "
        f"tau* {quality.thick_optical_depth:g}), tail by minimal polynomial extrapolation, tolerance "
        f"{quality.tolerance:g}; orders rendered {int(v['orders'].min())}-{int(v['orders'].max())}; "
        f"{cv.renders} POV-Ray renders. Cycles: {cv.cycles_samples} paths per value, volume bounces 1024.",
        "",
        *markdown_lines(["check", "criterion", "worst", "result"], [
            ["POV-Ray multiple vs adding-doubling, hemispherical R, T", f"abs <= {AD_TOLERANCE}",
             f"{ad.max():.4f} ({slab(worst_ad)})", "PASS" if (ad <= AD_TOLERANCE).all() else "FAIL"],
            ["POV-Ray multiple vs Cycles, nadir R, T", f"<= {CYCLES_SIGMAS:g} SE + {CYCLES_TOLERANCE}",
             f"{ratio.max():.3f} of the allowance ({slab(worst_cy)})", "PASS" if (ratio <= 1).all() else "FAIL"],
            [f"POV-Ray multiple vs adding-doubling, nadir (where it converges, {int(nadir_ok.sum())} slabs)",
             "reported", f"R {np.nanmax(np.abs(v['R_pov_multiple'] - v['R_ad_nadir'])):.4f}, "
             f"T {np.nanmax(np.abs(v['T_pov_multiple'] - v['T_ad_nadir'])):.4f}", "-"],
            ["truncation (last change of the extrapolated sum)", f"< {quality.tolerance:g} where converged",
             f"{np.nanmax(v['truncation']):.2g}", "-"],
            ["same orders, tail as one geometric series instead, vs adding-doubling", "reported",
             f"{geometric.max():.4f} ({slab(int(np.argmax(geometric.max(axis=1))))})", "-"],
        ]),
        "",
        "## Single-scattering deficit (nadir; what POV-Ray's media miss on their own)",
        "",
        f"Multiple minus single scattering: R up to {deficit_r.max():.4f}, T up to {deficit_t.max():.4f}; "
        f"at albedo >= 0.99 and tau >= 1 the single-scattering R is "
        f"{np.nanmedian((v['R_pov_single'] / v['R_pov_multiple'])[(v['albedo'] >= 0.99) & (v['tau'] >= 1)]):.2f} "
        "of the multiple-scattering R (median).",
        "",
        "Full table: crossval.csv; figure: crossval.png.",
        "",
    ]
    return "\n".join(lines)


def plot_crossval(path, cv: CrossValidation) -> None:
    """Rows: hemispherical R, T (POV-Ray multiple vs adding-doubling); nadir R, T
    (POV-Ray single and multiple vs Cycles).  Columns: g."""
    plt = pyplot()
    v = cv.values
    gs = np.unique(v["g"])
    albedos = np.unique(v["albedo"])
    colours = plt.cm.viridis(np.linspace(0, 0.9, albedos.size))
    fig, axes = plt.subplots(4, gs.size, figsize=(4.2 * gs.size, 12), constrained_layout=True, squeeze=False)
    for column, g in enumerate(gs):
        for albedo, colour in zip(albedos, colours):
            sel = np.flatnonzero((v["g"] == g) & (v["albedo"] == albedo))
            sel = sel[np.argsort(v["tau"][sel])]
            tau = v["tau"][sel]
            for row, q in enumerate("RT"):
                ax = axes[row, column]
                ax.plot(tau, v[f"{q}_pov_hemispherical"][sel], "-", color=colour, label=f"albedo {albedo:g}")
                ax.plot(tau, v[f"{q}_ad_hemispherical"][sel], "o", mfc="none", color=colour)
                ax.set_title(f"hemispherical {q}, g {g:g}: POV-Ray (lines), adding-doubling (o)", fontsize=8)
                ax = axes[row + 2, column]
                ax.plot(tau, v[f"{q}_pov_multiple"][sel], "-", color=colour, label=f"albedo {albedo:g}")
                ax.plot(tau, v[f"{q}_pov_single"][sel], ":", color=colour)
                ax.errorbar(tau, v[f"{q}_cycles"][sel], yerr=3 * v[f"{q}_cycles_se"][sel], fmt="x", color=colour)
                ax.set_title(f"nadir {q}, g {g:g}: POV-Ray multiple (-), single (:), Cycles (x)", fontsize=8)
    for ax in axes.ravel():
        ax.set_xscale("log")
        ax.set_xlabel("optical thickness tau")
    axes[0, 0].legend(fontsize=7)
    save_figure(fig, path, dpi=90)


def write_faces_crossval(folder, cv: FacesCrossValidation, quality: OrdersQuality, argv: list[str]) -> list[str]:
    """``crossval_faces.csv``, ``summary.md``, ``crossval_faces.png``, ``manifest.json`` and
    ``index.html`` into ``folder``; the names."""
    folder = Path(folder)
    v = cv.values
    write_csv(folder / "crossval_faces.csv", FACES_COLUMNS, [[row[c] for c in FACES_COLUMNS] for row in cv.rows()])
    (folder / "summary.md").write_text(faces_summary(cv, quality))
    plot_faces_crossval(folder / "crossval_faces.png", cv)
    outputs = ["crossval_faces.csv", "summary.md", "crossval_faces.png"]
    empty = ForwardResult(np.zeros(0), np.zeros(0))
    whole = LeafParams(sigma_a=v["tau"] * (1 - v["albedo"]), sigma_s=v["tau"] * v["albedo"], g=v["g"])
    manifest = build_manifest(argv, whole, quality.media, empty, outputs)
    manifest.update(orders_quality=asdict(quality), cycles_samples=cv.cycles_samples, cycles_seed=1,
                    renders=cv.renders, note="parameters: the whole leaves (both layers' depths summed); "
                    "the layers' shares and the indices are in crossval_faces.csv",
                    packages_crossval=package_versions(("iadpython", "bpy")))
    write_manifest(folder / "manifest.json", manifest)
    write_index_html(folder)
    return outputs + ["manifest.json", "index.html"]


def faces_summary(cv: FacesCrossValidation, quality: OrdersQuality) -> str:
    """The report: the agreement table, and every leaf's answers."""
    v = cv.values
    exact = cv.exact
    pov = np.abs(cv.pov_error)
    pov[~exact] = np.nan
    ratio = cv.cycles_error_ratio
    z = np.abs(cv.cycles_z[exact])
    pov_vs_cycles = np.abs(np.stack([v["R_pov"] - v["R_cycles"], v["T_pov"] - v["T_cycles"]], axis=1))[~exact]

    def leaf(i):
        layers = (f", two layers (upper shares {v['upper_absorption_share'][i]:.2g} / "
                  f"{v['upper_scattering_share'][i]:.2g})" if v["layers"][i] == 2 else "")
        return f"tau {v['tau'][i]:.3g}, albedo {v['albedo'][i]:.4g}, g {v['g'][i]:.2g}, n {v['n'][i]:.3g}{layers}"

    def cell(q, name, i):
        value = v[f"{q}_{name}"][i]
        return "-" if not np.isfinite(value) else f"{value:.5f}"

    worst_pov = int(np.argmax(np.nan_to_num(pov, nan=-1.0).max(axis=1)))  # among the leaves with an exact value
    worst_cy = int(np.argmax(ratio.max(axis=1)))
    n_leaves = v["tau"].size
    rows = [[f"{int(v['layers'][i])}", f"{v['tau'][i]:.3g}", f"{v['albedo'][i]:.4g}", f"{v['g'][i]:.2g}",
             f"{v['n'][i]:.3g}", cell("R", "exact", i), cell("R", "pov", i),
             f"{v['R_cycles'][i]:.5f} +- {v['R_cycles_se'][i]:.5f}", cell("T", "exact", i), cell("T", "pov", i),
             f"{v['T_cycles'][i]:.5f} +- {v['T_cycles_se'][i]:.5f}"] for i in range(n_leaves)]
    lines = [
        "# Dielectric faces: POV-Ray and Blender Cycles against exact solutions",
        "",
        f"{n_leaves} leaves whose outer faces are an index step n against air, {int((v['layers'] == 1).sum())} "
        f"slabs and {int((v['layers'] == 2).sum())} of two layers (no index step between them), unit thickness "
        f"per layer, optical thickness {v['tau'].min():.3g}-{v['tau'].max():.3g}, albedo {v['albedo'].min():.3g}-"
        f"{v['albedo'].max():.4g}, g {v['g'].min():.2g}-{v['g'].max():.2g}, n {v['n'].min():.3g}-{v['n'].max():.3g}; "
        "a beam along the normal, hemispherical detector (an integrating sphere).",
        "",
        "- **exact**: iadpython's `Sample(n=...)`, Fresnel boundaries (`harness.physics.dielectric_slab.dielectric_slab`), "
        "for the slabs and for two equal layers; the exact adding of the layers' matrices "
        "(`harness.physics.adding_doubling.stacked_slabs_fluxes`) for two layers at n = 1; none for two "
        "unequal layers with faces, where POV-Ray and Cycles are compared with each other.",
        "- **POV-Ray**: the faces as geometry in its transport, `interior { ior n }` with Fresnel reflection, "
        f"successive orders (`harness.render.dielectric_orders`; {quality.streams} streams per hemisphere, "
        f"{quality.forward_streams} for g >= {quality.forward_g}; orders rendered {int(v['orders'].min())}-"
        f"{int(v['orders'].max())}; {cv.renders} renders).",
        f"- **Cycles**: a smooth Glass BSDF on the leaf's box (two boxes, open where they meet), {cv.cycles_samples} "
        "paths per value, volume bounces 1024; the camera above the leaf under a uniform sky over the upper (R) "
        "or the lower (T) hemisphere, which by reciprocity gives the hemispherical R and T for a beam along the "
        "normal (`harness.render.cycles.render_cycles_faces`).",
        "",
        *markdown_lines(["check", "criterion", "worst", "result"], [
            [f"POV-Ray vs exact, R, T ({int(exact.sum())} leaves)", f"abs <= {POV_TOLERANCE}",
             f"{np.nanmax(pov):.5f} ({leaf(worst_pov)})", "PASS" if np.nanmax(pov) <= POV_TOLERANCE else "FAIL"],
            ["Cycles vs exact (vs POV-Ray where there is none), R, T", f"<= {CYCLES_SIGMAS:g} SE + {CYCLES_TOLERANCE}",
             f"{ratio.max():.3f} of the allowance ({leaf(worst_cy)})", "PASS" if (ratio <= 1).all() else "FAIL"],
            ["Cycles vs exact, in standard errors", "reported",
             f"largest {z.max():.2f} SE; {int((z > 2).sum())} of {z.size} values beyond 2 SE", "-"],
            ["Cycles vs exact, its measured budget (tests/test_cycles.py)",
             f"<= {CYCLES_FACES_BUDGET[0]:g} SE + {CYCLES_FACES_BUDGET[1]:g}",
             f"{int(cv.within_cycles_budget[cv.exact].sum())} of {2 * int(cv.exact.sum())} values within",
             "-"],
            [f"POV-Ray vs Cycles where there is no exact value ({int((~exact).sum())} leaves)", "reported",
             f"{pov_vs_cycles.max():.5f}" if pov_vs_cycles.size else "-", "-"],
        ]),
        "",
        *markdown_lines(["layers", "tau", "albedo", "g", "n", "R exact", "R POV-Ray", "R Cycles",
                         "T exact", "T POV-Ray", "T Cycles"], rows),
        "",
        "Full table: crossval_faces.csv (with the upper layer's shares of the depths); figure: crossval_faces.png.",
        "",
    ]
    return "\n".join(lines)


def plot_faces_crossval(path, cv: FacesCrossValidation) -> None:
    """R and T minus the exact value (POV-Ray where there is none) per leaf: POV-Ray (o),
    Cycles (x, 3 SE bars)."""
    plt = pyplot()
    v = cv.values
    x = np.arange(v["tau"].size)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    for ax, q in zip(axes, "RT"):
        reference = np.where(cv.exact, v[f"{q}_exact"], v[f"{q}_pov"])
        ax.axhline(0.0, color="0.6", lw=0.8)
        for bound in (-POV_TOLERANCE, POV_TOLERANCE):
            ax.axhline(bound, color="0.8", ls="--", lw=0.8)
        ax.plot((x - 0.1)[cv.exact], (v[f"{q}_pov"] - reference)[cv.exact], "o", label="POV-Ray")
        ax.errorbar(x + 0.1, v[f"{q}_cycles"] - reference, yerr=3 * v[f"{q}_cycles_se"], fmt="x",
                    label="Cycles (3 SE)")
        ax.set_xticks(x, [f"{'2 layers' if v['layers'][i] == 2 else 'slab'}\ntau {v['tau'][i]:g}\n"
                          f"w {v['albedo'][i]:.3g}\ng {v['g'][i]:g}\nn {v['n'][i]:g}"
                          + ("" if cv.exact[i] else "\n(vs POV-Ray)") for i in x], fontsize=6)
        ax.set_ylabel(f"{q} minus exact")
        ax.set_title(f"hemispherical {q}, leaves with dielectric faces (dashed: +-{POV_TOLERANCE})", fontsize=9)
    axes[0].legend(fontsize=8)
    save_figure(fig, path, dpi=90)
