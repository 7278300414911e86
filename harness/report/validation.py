"""The report of ``python -m harness validate``: POV-Ray single scattering against the closed form.

:func:`write_validation` writes the run folder: ``validation.csv`` (one row per
slab), ``validation.png`` (each slab's error over its tolerance), ``summary.md``
and ``manifest.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.report.figures import pyplot, save_figure
from harness.report.html import write_index_html
from harness.report.manifest import build_manifest, run_record, write_manifest
from harness.report.tables import markdown_table, write_csv
from harness.scene.batch import MediaQuality
from harness.validate.validation import ABS_TOL, REL_TOL, Comparison

__all__ = ["VALIDATION_COLUMNS", "plot_validation", "validation_summary", "write_validation", "write_validation_csv"]

#: Columns of ``validation.csv``.
VALIDATION_COLUMNS = ["sigma_a", "sigma_s", "g", "thickness", "tau", "R_render", "R_exact", "T_render", "T_exact"]


def write_validation(folder, comparison: Comparison, quality: MediaQuality, argv: list[str]) -> list[str]:
    """``validation.csv``, ``validation.png``, ``summary.md``, ``manifest.json`` and ``index.html`` into ``folder``;
    the names."""
    folder = Path(folder)
    write_validation_csv(folder / "validation.csv", comparison)
    plot_validation(folder / "validation.png", comparison)
    (folder / "summary.md").write_text(validation_summary(comparison, quality))
    outputs = ["validation.csv", "validation.png", "summary.md"]
    write_manifest(folder / "manifest.json",
                   build_manifest(argv, comparison.params, quality, comparison.rendered, outputs),
                   run_record(comparison.rendered))
    write_index_html(folder)
    return outputs + ["manifest.json", "index.html"]


def write_validation_csv(path, c: Comparison) -> None:
    """One row per slab: its parameters, optical thickness, rendered and exact R and T."""
    p = c.params
    rows = zip(
        p.sigma_a, p.sigma_s, p.g, p.thickness, p.optical_thickness,
        c.rendered.reflectance, c.exact.reflectance, c.rendered.transmittance, c.exact.transmittance,
    )
    write_csv(path, VALIDATION_COLUMNS, rows)


def validation_summary(c: Comparison, quality: MediaQuality) -> str:
    """Markdown: the grid, the tolerance, the worst error of R and T, the worst slab, PASS or FAIL."""
    worst = c.worst()
    r_err = np.abs(c.rendered.reflectance - c.exact.reflectance)
    t_err = np.abs(c.rendered.transmittance - c.exact.transmittance)
    table = markdown_table(["quantity", "max abs error", "max error / tolerance"],
                           [["R", f"{r_err.max():.3g}", f"{c.reflectance_ratio.max():.3f}"],
                            ["T", f"{t_err.max():.3g}", f"{c.transmittance_ratio.max():.3f}"]])
    return (
        "# POV-Ray single scattering against the closed form\n\n"
        f"{len(c.params)} slabs, optical thickness {c.params.optical_thickness.min():.3g}-"
        f"{c.params.optical_thickness.max():.3g}, g {c.params.g.min():.2g} to {c.params.g.max():.2g}; "
        f"media method {quality.method}, {quality.intervals} intervals x {quality.samples} samples.\n\n"
        f"Tolerance: max({ABS_TOL:g} absolute, {REL_TOL:.1%} relative).\n\n"
        + table + "\n"
        f"Worst case: {worst['quantity']} of sigma_a={worst['sigma_a']:.4g}, sigma_s={worst['sigma_s']:.4g}, "
        f"g={worst['g']:.2g}: rendered {worst['rendered']:.6g}, exact {worst['exact']:.6g}.\n\n"
        f"Result: {'PASS' if c.passed else 'FAIL'}.\n"
    )


def plot_validation(path, c: Comparison) -> None:
    """Each slab's signed error over its tolerance against optical thickness, R and T side by side."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True, sharey=True)
    tau = c.params.optical_thickness
    for name, ax in zip(("reflectance", "transmittance"), axes):
        exact = getattr(c.exact, name)
        signed = (getattr(c.rendered, name) - exact) / np.maximum(ABS_TOL, REL_TOL * np.abs(exact))
        scatter = ax.scatter(tau, signed, c=c.params.g, cmap="coolwarm", s=14, vmin=-0.9, vmax=0.9)
        ax.axhline(1.0, color="k", ls=":", lw=0.8)
        ax.axhline(-1.0, color="k", ls=":", lw=0.8)
        ax.set_xscale("log")
        ax.set_ylim(-1.2, 1.2)
        ax.set_xlabel("optical thickness tau")
        ax.set_title(f"{name}: POV-Ray vs closed form")
    axes[0].set_ylabel(f"(rendered - exact) / max({ABS_TOL:g}, {REL_TOL:.1%} x exact)")
    fig.colorbar(scatter, ax=axes, label="Henyey-Greenstein g")
    save_figure(fig, path, dpi=110)
