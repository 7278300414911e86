"""harness.physics.plate_stack: the pile of plates against prosail's PROSPECT-D (an independent
implementation of the same model), its limits, and bad input."""

import numpy as np
import pytest

from harness.model.biochemistry import LeafBiochemistry, absorption_depth
from harness.model.prospect_coefficients import read_prospect_d
from harness.physics.plate_stack import diffuse_plate_transmissivity, plate_stack

prosail = pytest.importorskip("prosail")


@pytest.mark.parametrize("plates, cab, car, brown, cw, cm, ant", [
    (1.0, 70.0, 12.0, 0.3, 0.02, 0.008, 3.0), (1.6, 40.0, 8.0, 0.0, 0.012, 0.005, 0.0),
    (2.7, 10.0, 3.0, 0.0, 0.005, 0.002, 0.0), (3.9, 100.0, 25.0, 1.0, 0.04, 0.02, 10.0)])
def test_pile_is_prospect_d_for_the_same_absorption(plates, cab, car, brown, cw, cm, ant):
    # the same K, C, n and alpha as prosail's run_prospect: the same R and T to rounding
    _, r, t = prosail.run_prospect(plates, cab, car, brown, cw, cm, ant=ant, prospect_version="D")
    table = read_prospect_d()
    leaf = LeafBiochemistry(chlorophyll=cab, carotenoids=car, anthocyanins=ant, brown=brown, water=cw,
                            dry_matter=cm)
    pile = plate_stack(absorption_depth(leaf, table), table.refractive_index, plates)
    np.testing.assert_allclose(pile.reflectance, r, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pile.transmittance, t, rtol=0, atol=1e-12)
    assert not pile.unscattered_transmittance.any()


def test_diffuse_transmissivity_limits():
    k = np.array([0.0, 1e-8, 0.5, 30.0])
    tau = diffuse_plate_transmissivity(k)
    assert tau[0] == 1.0 and tau[1] == pytest.approx(1.0, abs=1e-6)
    # isotropic light: the mean of exp(-k / mu) over the flux weight 2 mu dmu
    mu = np.linspace(1e-6, 1.0, 200_001)
    assert tau[2] == pytest.approx(np.trapz(2 * mu * np.exp(-0.5 / mu), mu), rel=1e-6)
    assert 0.0 <= tau[3] < 1e-12


def test_lossless_pile_conserves_energy_and_thickens_with_plates():
    n = np.full(3, 1.45)
    totals, reflectances = [], []
    for plates in (1.0, 2.0, 3.5):
        pile = plate_stack(np.zeros(3), n, plates)
        totals.append(pile.reflectance + pile.transmittance)
        reflectances.append(pile.reflectance[0])
    np.testing.assert_allclose(totals, 1.0, atol=1e-12)
    assert reflectances[0] < reflectances[1] < reflectances[2]


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="plates must be >= 1"):
        plate_stack(np.ones(2), np.full(2, 1.4), 0.5)
    with pytest.raises(ValueError, match=">= 0"):
        diffuse_plate_transmissivity([-0.1])
    with pytest.raises(ValueError, match="finite"):
        diffuse_plate_transmissivity([np.nan])
