"""The slab's coefficient calibration (harness.loop.calibration), its leave-species-out folds
(harness.validate.species_cv), the shipped table and the fit's coefficients pass-through.

(The radiometric calibration of the POV-Ray scenes is tests/test_calibration.py.)
"""

from __future__ import annotations

import csv
from collections import Counter

import numpy as np
import pytest

from harness.loop.calibration import (CALIBRATED, MEASURED, STRUCTURE_EFFECTS, TrainingLeaf, calibrate, coefficients_from_matrix,
                                      fit_coefficients, invert_absorption, support)
from harness.loop.closed_loop import fit_leaf
from harness.loop.effects import simulate
from harness.model.biochemistry import LeafBiochemistry
from harness.model.prospect_coefficients import (CONSTITUENTS, format_table, parse_table, read_prospect_d,
                                                 read_slab_coefficients, SLAB_TABLE_VERSION)
from harness.validate.species_cv import species_folds

# --------------------------------------------------------------------------- folds


def _labels():
    rng = np.random.default_rng(3)
    names = ["Acer"] * 30 + [f"sp{k:02d}" for k in range(12) for _ in range(1 + k % 3)]
    return list(rng.permutation(names))


def test_folds_never_split_a_species_and_hold_every_leaf_once():
    labels = _labels()
    folds = species_folds(labels, n_other=4)
    assert folds[0].name == "Acer" and folds[0].species == ("Acer",)
    assert len(folds) == 5
    seen = [i for f in folds for i in f.indices]
    assert sorted(seen) == list(range(len(labels)))
    owner = {}
    for f in folds:
        for i in f.indices:
            assert labels[i] in f.species
            assert owner.setdefault(labels[i], f.name) == f.name  # a species in one fold only


def test_folds_are_deterministic_and_balanced():
    labels = _labels()
    a, b = species_folds(labels), species_folds(list(labels))
    assert a == b
    # the same species in another leaf order: the same species per fold
    order = np.random.default_rng(1).permutation(len(labels))
    c = species_folds([labels[i] for i in order])
    assert [f.species for f in c] == [f.species for f in a]
    sizes = [len(f) for f in a[1:]]
    # 12 species of 1-3 leaves dealt greedily: the folds differ by at most one species' size
    assert max(sizes) - min(sizes) <= 3


def test_folds_refuse_bad_labels():
    with pytest.raises(ValueError, match="species label"):
        species_folds(["a", "", "b"])
    with pytest.raises(ValueError, match="no leaf"):
        species_folds(["a", "b"], own_fold="c")
    with pytest.raises(ValueError, match="n_other"):
        species_folds(["a", "b"], n_other=0)


# --------------------------------------------------------------------------- step (c) and the table


def test_weighted_nnls_recovers_exact_coefficients_and_keeps_fixed_ones():
    rng = np.random.default_rng(0)
    conc = np.column_stack([rng.uniform(10, 70, 40), rng.uniform(2, 15, 40), rng.uniform(0.005, 0.03, 40),
                            rng.uniform(0.002, 0.012, 40)])
    k_true = np.column_stack([rng.uniform(0.0, 0.05, 7), rng.uniform(0, 0.1, 7), rng.uniform(0, 50, 7),
                              rng.uniform(0, 30, 7)])
    mask = np.ones_like(k_true, dtype=bool)
    mask[3:, :2] = False  # pigments not fitted at the last four wavelengths
    k_true[3:, :2] = [0.01, 0.002]
    tau = conc @ k_true.T
    weight = rng.uniform(0.1, 2.0, tau.shape)
    k, misfit = fit_coefficients(conc, tau, weight, mask=mask, fixed=k_true)
    np.testing.assert_allclose(k, k_true, rtol=1e-8, atol=1e-12)
    assert misfit.max() < 1e-9
    # an unmeasured point (NaN, weight 0) changes nothing
    tau_nan, w0 = tau.copy(), weight.copy()
    tau_nan[5, 2], w0[5, 2] = np.nan, 0.0
    np.testing.assert_allclose(fit_coefficients(conc, tau_nan, w0, mask=mask, fixed=k_true)[0], k_true, rtol=1e-8,
                               atol=1e-12)


def test_support_of_prospect_d():
    table = read_prospect_d()
    mask = support(table)
    wl = table.wavelength_nm
    assert wl[mask[:, MEASURED.index("chlorophyll")]].max() == 766
    assert wl[mask[:, MEASURED.index("carotenoids")]].max() == 558
    assert wl[mask[:, MEASURED.index("water")]].min() == 932
    assert mask[:, MEASURED.index("dry_matter")].all()


def test_table_text_round_trips():
    base = read_prospect_d().at(np.arange(400.0, 2451.0, 50.0))
    text = format_table(base, ["made by a test"])
    back = parse_table(text)
    np.testing.assert_allclose(back.wavelength_nm, base.wavelength_nm)
    np.testing.assert_allclose(back.matrix(), base.matrix(), rtol=1e-6)  # 7 significant digits written
    np.testing.assert_allclose(back.refractive_index, base.refractive_index, atol=1e-6)


def test_earlier_slab_table_stays_readable_and_bad_versions_are_refused():
    v1, current = read_slab_coefficients(1), read_slab_coefficients()
    assert current.source == read_slab_coefficients(SLAB_TABLE_VERSION).source
    np.testing.assert_array_equal(v1.wavelength_nm, current.wavelength_nm)
    # version 1 calibrated chlorophyll too (it fell to 0 below 430 nm); the current one keeps PROSPECT-D's
    assert not np.allclose(v1.specific["chlorophyll"], current.specific["chlorophyll"])
    with pytest.raises(ValueError, match="no slab coefficient table version 99"):
        read_slab_coefficients(99)
    with pytest.raises(TypeError, match="version must be an int"):
        read_slab_coefficients("1")


def test_shipped_slab_table():
    slab = read_slab_coefficients()
    base = read_prospect_d().at(slab.wavelength_nm)
    assert slab.wavelength_nm[0] == 400 and 2400 <= slab.wavelength_nm[-1] <= 2450  # the calibration grid
    np.testing.assert_allclose(slab.refractive_index, base.refractive_index, atol=1e-6)
    for name in ("anthocyanins", "brown", "chlorophyll", "carotenoids"):  # not calibrated: PROSPECT-D's
        np.testing.assert_allclose(slab.specific[name], base.specific[name], rtol=1e-6, atol=1e-12)
    assert all((slab.specific[c] >= 0).all() for c in CONSTITUENTS)
    assert any(not np.allclose(slab.specific[c], base.specific[c], rtol=1e-3) for c in CALIBRATED)


def test_retrieval_reads_the_uncalibrated_columns_at_every_nm():
    from harness.loop.calibration import retrieval_coefficients

    fine, slab, pd = retrieval_coefficients(), read_slab_coefficients(), read_prospect_d()
    inside = pd.wavelength_nm <= slab.wavelength_nm[-1]
    np.testing.assert_array_equal(fine.wavelength_nm, pd.wavelength_nm[inside])
    for name in CONSTITUENTS:
        if name in CALIBRATED:  # its rows, linearly between them
            np.testing.assert_array_equal(fine.at(slab.wavelength_nm).specific[name], slab.specific[name])
        else:
            np.testing.assert_array_equal(fine.specific[name], pd.specific[name][inside])


# --------------------------------------------------------------------------- the slab model


def _scaled(wl, factors):
    base = read_prospect_d().at(wl)
    m = base.matrix().copy()
    for name, f in factors.items():
        m[:, CONSTITUENTS.index(name)] *= f
    return coefficients_from_matrix(wl, base.refractive_index, m, "scaled")


def test_fit_leaf_uses_the_coefficients_it_is_given():
    wl = np.arange(400.0, 2451.0, 25.0)
    table = _scaled(wl, {"water": 1.3})
    truth = LeafBiochemistry(chlorophyll=35, carotenoids=8, anthocyanins=0, brown=0, water=0.012, dry_matter=0.005,
                             scattering=3.0, g=0.5)
    sim = simulate(truth, wl, STRUCTURE_EFFECTS, coefficients=table)
    free = ("chlorophyll", "water", "dry_matter", "scattering")
    start = truth.replace(chlorophyll=20, water=0.02, dry_matter=0.01, scattering=2.0)
    right = fit_leaf(wl, sim.reflectance, sim.transmittance, STRUCTURE_EFFECTS, free=free, start=start,
                     coefficients=table, effect_start={"surface.alpha_deg": 40.0})
    wrong = fit_leaf(wl, sim.reflectance, sim.transmittance, STRUCTURE_EFFECTS, free=free, start=start,
                     effect_start={"surface.alpha_deg": 40.0})
    assert right.leaf.water == pytest.approx(0.012, rel=1e-3)
    # PROSPECT-D's water K is 1/1.3 of the truth: the same absorption needs 1.3 x the water
    assert wrong.leaf.water == pytest.approx(0.012 * 1.3, rel=0.05)


def test_a_visible_model_error_leaks_into_the_whole_spectrum_water_but_not_into_the_subdomain_refit():
    """Data whose chlorophyll K below 520 nm is twice the fit's: the whole-spectrum fit trades
    that error against water and dry matter, the 1700-2400 nm refit cannot (the reason for the
    domain, Féret et al. 2019)."""
    from harness.loop.calibration import fit_calibrated

    wl = np.arange(400.0, 2451.0, 25.0)
    base = read_prospect_d().at(wl)
    m = np.array(base.matrix(), dtype=float)
    m[:, CONSTITUENTS.index("chlorophyll")] *= np.where(wl < 520, 2.0, 1.0)
    truth = LeafBiochemistry(chlorophyll=40, carotenoids=9, anthocyanins=0, brown=0, water=0.012, dry_matter=0.005,
                             scattering=3.0, g=0.6)
    sim = simulate(truth, wl, STRUCTURE_EFFECTS, {"surface.alpha_deg": 50.0, "two_layer.absorption_share": 0.6,
                                                  "two_layer.scattering_share": 0.3},
                   coefficients=coefficients_from_matrix(wl, base.refractive_index, m, "blue x2"))
    fit = fit_calibrated(wl, sim.reflectance, sim.transmittance, coefficients=base)
    # measured: whole-spectrum water 0.66% low, dry matter 0.33% low; the refit within 1e-10
    assert abs(fit.whole.leaf.water / 0.012 - 1) > 3e-3
    assert fit.subdomain.leaf.water == pytest.approx(0.012, rel=1e-6)
    assert fit.subdomain.leaf.dry_matter == pytest.approx(0.005, rel=1e-6)
    # the retrieval takes dry matter from the refit, water and the pigments from the whole spectrum
    assert (fit.leaf.water, fit.leaf.dry_matter) == (fit.whole.leaf.water, fit.subdomain.leaf.dry_matter)
    assert fit.leaf.chlorophyll == fit.whole.leaf.chlorophyll and fit.subdomain.leaf.chlorophyll == fit.leaf.chlorophyll
    assert (fit.rmse_r, fit.rmse_t) == (fit.whole.rmse_r, fit.whole.rmse_t)
    # without the domain, or asked not to, the whole spectrum's values stand
    vnir = wl <= 1000
    short = fit_calibrated(wl[vnir], sim.reflectance[vnir], sim.transmittance[vnir], coefficients=base.at(wl[vnir]))
    assert short.subdomain is None and short.leaf == short.whole.leaf
    assert fit_calibrated(wl, sim.reflectance, sim.transmittance, coefficients=base, subdomain=False).subdomain is None


def test_absorption_inversion_recovers_a_known_depth():
    wl = np.arange(400.0, 2451.0, 25.0)
    table = read_prospect_d().at(wl)
    leaf = LeafBiochemistry(chlorophyll=40, carotenoids=9, anthocyanins=0, brown=0, water=0.012, dry_matter=0.005,
                            scattering=3.0, g=0.5)
    params = {"surface.alpha_deg": 50.0}
    sim = simulate(leaf, wl, STRUCTURE_EFFECTS, params, coefficients=table)
    tau, weight, r, t = invert_absorption(wl, sim.reflectance, sim.transmittance, leaf, params, table)
    truth = table.matrix() @ leaf.concentrations()
    sensitive = weight > 1e-3  # where tau_a still changes R or T (not the opaque visible)
    # measured: within 2e-3 relative where sensitive (the slab table's 1e-5 error over dR/dtau)
    np.testing.assert_allclose(tau[sensitive], truth[sensitive], rtol=2e-3)
    assert sensitive.sum() > 0.8 * wl.size
    np.testing.assert_allclose(r, sim.reflectance, atol=2e-5)
    np.testing.assert_allclose(t, sim.transmittance, atol=2e-5)


def _synthetic_leaves(table, n=16, seed=7, noise=0.001):
    rng = np.random.default_rng(seed)
    wl = table.wavelength_nm
    leaves = []
    for k in range(n):
        truth = LeafBiochemistry(chlorophyll=rng.uniform(15, 70), carotenoids=rng.uniform(3, 15), anthocyanins=0,
                                 brown=0, water=rng.uniform(0.006, 0.025), dry_matter=rng.uniform(0.002, 0.012),
                                 scattering=rng.uniform(1.5, 5.0), scattering_exponent=rng.uniform(-0.3, 0.5),
                                 g=rng.uniform(0.4, 0.8))
        layers = {"two_layer.absorption_share": rng.uniform(0.3, 0.8), "two_layer.scattering_share": rng.uniform(0.1, 0.6)}
        sim = simulate(truth, wl, STRUCTURE_EFFECTS, {"surface.alpha_deg": rng.uniform(30, 70), **layers},
                       coefficients=table)
        r = sim.reflectance + rng.normal(0, noise, wl.size)
        t = sim.transmittance + rng.normal(0, noise, wl.size)
        leaves.append(TrainingLeaf(f"syn{k}", wl, r, t, {c: getattr(truth, c) for c in MEASURED}))
    return leaves


@pytest.mark.slow
def test_calibration_recovers_a_known_water_scaling():
    """Leaves made with PROSPECT-D's K but water x 1.3, through the calibration's own slab model,
    with white noise 0.001; the calibration starts from PROSPECT-D's K.

    Measured (seed 8, 16 two-layer leaves, 20 nm, 2 passes, structure by variable projection):
    median ratio to PROSPECT-D's K 1.3075 for water (1100-2400 nm), 0.989 for dry matter (same
    band); median structure RMSE 0.0190 with PROSPECT-D's K, 0.00111 with the calibrated K (the
    noise: 0.001).  With the one-layer slab and all four K calibrated (2026-12-15) it was 1.306 and
    0.981, chlorophyll 1.004 and carotenoids 0.994; with the structure fitted plainly at
    tau_a = sum C K instead (``projected=False``) water 1.223 after 2 passes and 1.262 after 5,
    carotenoids 0.82 after 5: the structure absorbs part of the K error.
    """
    wl = np.arange(400.0, 2451.0, 20.0)
    truth = _scaled(wl, {"water": 1.3})
    cal = calibrate(_synthetic_leaves(truth, seed=8), iterations=2)
    base = read_prospect_d().at(wl)

    def ratio(name, lo, hi):
        band = (wl >= lo) & (wl <= hi)
        return np.median(cal.coefficients.specific[name][band] / base.specific[name][band])

    assert ratio("water", 1100, 2400) == pytest.approx(1.3, rel=0.02)  # measured 0.6%
    assert ratio("dry_matter", 1100, 2400) == pytest.approx(1.0, rel=0.05)  # measured 1.1%
    for pigment in ("chlorophyll", "carotenoids"):  # not calibrated: their share is taken out at PROSPECT-D's K
        np.testing.assert_array_equal(cal.coefficients.specific[pigment], base.specific[pigment])
    first, second = cal.iterations
    assert second.structure_rmse < 0.0015 < first.structure_rmse  # measured 0.00111 and 0.0190


@pytest.mark.slow
@pytest.mark.requires_angers
def test_calibration_on_a_few_angers_leaves(angers_dir):
    from harness.io.spectra import read_angers
    from harness.model.biochemistry import angers_truth

    spectra = read_angers(angers_dir, ["an03r0001", "an03r0010", "an03r0052", "an03r0099", "an03r0187",
                                       "an03r0273"], wavelength_range_nm=(400.0, 2450.0))
    leaves = []
    for s in spectra:
        keep = s.wavelength_nm % 50 == 0
        leaves.append(TrainingLeaf(s.sample_id, s.wavelength_nm[keep], s.reflectance[keep], s.transmittance[keep],
                                   angers_truth(s.metadata)))
    species = Counter(str(s.metadata["scientific_name"]) for s in spectra)
    assert sum(species.values()) == 6
    cal = calibrate(leaves, iterations=2)
    k = cal.coefficients.matrix()
    assert np.isfinite(k).all() and (k >= 0).all()
    # the recalibrated K fit their own training leaves better than PROSPECT-D's (measured with the
    # plain structure fit: median RMSE of R and T 0.018 -> 0.014 on 8 leaves, 0.0186 -> 0.0175 on 35)
    assert cal.iterations[1].structure_rmse < cal.iterations[0].structure_rmse
    assert cal.iterations[1].inverted_rmse <= cal.iterations[1].structure_rmse


# --------------------------------------------------------------------------- leave-species-out, end to end


@pytest.mark.slow
def test_species_cv_retrieves_water_better_with_the_folds_calibration_and_reports_it(tmp_path):
    """Twelve leaves made with water K x 1.3 in four "species": every fold's calibration, on the
    other species only, learns the water K, so the held-out water comes out closer than with
    PROSPECT-D's K (which needs 1.3 x the water for the same absorption); the report says so."""
    from harness.loop.species_cv import species_cv
    from harness.report.species_cv import coefficient_table_text, write_species_cv

    wl = np.arange(400.0, 2451.0, 25.0)
    leaves = _synthetic_leaves(_scaled(wl, {"water": 1.3}), n=12, seed=3)
    species = ["a"] * 5 + ["b"] * 3 + ["c"] * 2 + ["d"] * 2
    cv = species_cv(leaves, species, iterations=1, n_other=2)
    assert [o.fold.name for o in cv.folds] == ["a", "other-1", "other-2"]
    assert sorted(r.sample_id for r in cv.leaves) == sorted(leaf.sample_id for leaf in leaves)
    for outcome in cv.folds:  # calibrated without the fold's own leaves
        assert not set(outcome.calibration.training) & {leaves[i].sample_id for i in outcome.fold.indices}

    def water_rmse(model):
        return float(np.sqrt(np.mean([(r.estimated[model]["EWT"] - r.measured["EWT"]) ** 2 for r in cv.leaves])))

    # measured (seed 3, 25 nm): 0.00022 against 0.0057 g/cm2
    assert water_rmse("slab-calibrated") < 0.2 * water_rmse("slab-prospect-d")
    written = write_species_cv(tmp_path, cv, argv=["calibrate", "--test"], step_nm=25.0, source="synthetic",
                               wall_seconds=1.0, workers=1)
    assert {"report.md", "retrieval.csv", "coefficients.csv", "manifest.json", "index.html"} <= set(written)
    report = (tmp_path / "report.md").read_text()
    r = np.corrcoef([x.measured["Cab"] for x in cv.leaves], [x.measured["Car"] for x in cv.leaves])[0, 1]
    assert f"r = {r:.2f}" in report and "Goal met for" in report
    assert "from the whole spectrum (400-2450 nm)" in report and "1700-2400 nm alone" in report
    header = (tmp_path / "retrieval.csv").read_text().splitlines()[0].split(",")
    assert {f"{q}_{m}_whole" for q in ("EWT", "LMA") for m in ("slab-calibrated", "prospect-d")} <= set(header)
    # the generalisation report carries the same pooled table, and the scores per fold and pooled
    from harness.loop.runner import LoopConfig
    from harness.report.generalisation import write_generalisation
    from harness.report.species_cv import pooled_markdown

    gen = tmp_path / "generalisation"
    gen.mkdir()
    files = write_generalisation(gen, {}, {}, config=LoopConfig(), argv=["generalise", "--test"], seed=0,
                                 wall_seconds=1.0, workers=1, stability_source="none", retrieval_cv=cv,
                                 cv_step_nm=25.0)
    assert "retrieval_cv.csv" in files
    assert pooled_markdown(cv) in (gen / "report.md").read_text()
    scores = list(csv.DictReader((gen / "retrieval_cv.csv").open()))
    pooled = [row for row in scores if row["fold"] == "pooled" and row["model"] == "slab-calibrated"
              and row["quantity"] == "EWT"]
    assert len(pooled) == 1 and float(pooled[0]["rmse"]) == pytest.approx(water_rmse("slab-calibrated"), rel=1e-6)
    text = coefficient_table_text(cv.full, command="python -m harness calibrate --test", training="12 leaves")
    assert f"version {SLAB_TABLE_VERSION}." in text.splitlines()[0]
    np.testing.assert_allclose(parse_table(text).matrix(), cv.full.coefficients.matrix(), rtol=1e-6, atol=1e-12)
