"""The loop report's figures: the residual summary it stores and draws, the retrieval axes' units."""

from types import SimpleNamespace

import numpy as np
import pytest

from harness.loop.runner import QUANTITIES
from harness.model.regions import REGIONS
from harness.report.loop import (
    RESIDUAL_COLUMNS,
    read_residual_quantiles,
    residual_quantile_rows,
    residuals_figure,
    retrieval_figure,
)
from harness.report.tables import write_csv

MODELS = ("baseline (single scattering)", "declared base (multiple scattering)", "final (loop)", "PROSPECT-D anchor")


def _fit(wl, offset_r, offset_t, measured_r, measured_t):
    return SimpleNamespace(model_r=measured_r + offset_r, model_t=measured_t + offset_t)


def _synthetic_run(n_leaves=5, gap_leaf=True):
    """Leaves whose residual of every model is a known constant per leaf (leaf k: k * scale), one leaf with a gap."""
    results = []
    for k in range(n_leaves):
        wl = np.arange(400.0, 2401.0, 50.0)
        if gap_leaf and k == 0:
            wl = wl[(wl < 1350) | (wl > 1450)]  # a leaf with points left out, as in ANGERS (406-411 points)
        r, t = np.full(wl.size, 0.3), np.full(wl.size, 0.4)
        fits = [_fit(wl, s * k, -s * k, r, t) for s in (0.1, 0.01, 0.001, 0.002)]
        results.append(SimpleNamespace(wavelength_nm=wl, reflectance=r, transmittance=t, baseline=fits[0],
                                       loop=SimpleNamespace(final=fits[2], initial=fits[1]), base=fits[1],
                                       anchor=fits[3]))
    return results


def test_residual_quartiles_per_model_and_wavelength():
    header, rows = residual_quantile_rows(_synthetic_run())
    assert header == RESIDUAL_COLUMNS
    by = {(m, q, w): (n, lo, med, hi) for m, q, w, n, lo, med, hi in rows}
    assert {m for m, *_ in rows} == set(MODELS)
    # five leaves with residuals 0, s, 2s, 3s, 4s: quartiles s, 2s, 3s (numpy's linear percentiles)
    n, lo, med, hi = by[("final (loop)", "R", 500.0)]
    assert n == 5 and (lo, med, hi) == pytest.approx((0.001, 0.002, 0.003), abs=1e-12)
    n, lo, med, hi = by[("baseline (single scattering)", "T", 500.0)]
    assert (lo, med, hi) == pytest.approx((-0.3, -0.2, -0.1), abs=1e-12)
    # where leaf 0 has no point, the other four leaves (s..4s) still count: median 2.5 s
    n, lo, med, hi = by[("final (loop)", "R", 1400.0)]
    assert n == 4 and med == pytest.approx(0.0025, abs=1e-12)


def test_no_anchor_row_unless_every_leaf_has_one():
    results = _synthetic_run(3)
    results[1].anchor = None
    _, rows = residual_quantile_rows(results)
    assert "PROSPECT-D anchor" not in {m for m, *_ in rows}


def test_residual_summary_round_trips_through_its_csv(tmp_path):
    table = residual_quantile_rows(_synthetic_run())
    write_csv(tmp_path / "residual_quantiles.csv", *table)
    header, rows = read_residual_quantiles(tmp_path / "residual_quantiles.csv")
    assert header == table[0] and len(rows) == len(table[1])
    assert np.allclose(np.array([r[2:] for r in rows], dtype=float), np.array([r[2:] for r in table[1]], dtype=float),
                       rtol=1e-8)  # 9 significant digits in the CSV
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="expected columns"):
        read_residual_quantiles(tmp_path / "bad.csv")


def test_residuals_figure_draws_medians_bands_and_regions():
    from matplotlib.collections import PolyCollection

    fig = residuals_figure(residual_quantile_rows(_synthetic_run()), leaves=5)
    for ax in fig.axes[:2]:
        labelled = [line for line in ax.get_lines() if not line.get_label().startswith("_")]
        assert [line.get_label() for line in labelled] == list(MODELS)  # one median line per model, no per-leaf lines
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(bands) == len(MODELS)
        assert [t.get_text() for t in ax.texts] == [name.replace("_", " ") for name in REGIONS]
        assert "median" in ax.get_title() and "interquartile" in ax.get_title()
    final = next(line for line in fig.axes[0].get_lines() if line.get_label() == "final (loop)")
    assert np.allclose(final.get_ydata()[:3], 0.002)


def test_retrieval_figure_has_units_on_both_axes():
    rng = np.random.default_rng(0)
    truth = {q: rng.uniform(1, 2, 6) for q in QUANTITIES}
    est = {label: {q: v * rng.uniform(0.9, 1.1, 6) for q, v in truth.items()} for label in ("baseline", "final (loop)")}
    fig = retrieval_figure(truth, est)
    for ax, (q, spec) in zip(fig.axes, QUANTITIES.items()):
        unit = spec[3]
        assert f"({unit})" in ax.get_xlabel() and ax.get_ylabel() == f"retrieved {q} ({unit})"
        assert all(unit in t.get_text() for t in ax.get_legend().get_texts())
