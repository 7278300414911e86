"""Spectral regions and retrieval domains (harness.model.regions)."""

from __future__ import annotations

import numpy as np
import pytest

from harness.model.regions import (MIN_DOMAIN_WAVELENGTHS, REGIONS, WATER_DRY_MATTER_DOMAIN_NM, domain_mask,
                                   domain_points, region_masks)


def test_regions_split_every_wavelength_once():
    wl = np.arange(400.0, 2501.0, 1.0)
    masks = region_masks(wl)
    assert set(masks) == set(REGIONS)
    np.testing.assert_array_equal(sum(m.astype(int) for m in masks.values()), np.ones(wl.size, dtype=int))


def test_the_domain_holds_both_ends():
    lo, hi = WATER_DRY_MATTER_DOMAIN_NM
    mask = domain_mask([lo - 0.5, lo, 2000.0, hi, hi + 0.5])
    np.testing.assert_array_equal(mask, [False, True, True, True, False])


def test_a_reversed_domain_is_refused():
    with pytest.raises(ValueError, match="lower < upper"):
        domain_mask([2000.0], (2400.0, 1700.0))


def test_domain_points_skip_missing_values_and_too_few_points():
    wl = np.arange(1700.0, 2401.0, 50.0)  # 15 wavelengths in the domain
    r = np.full(wl.size, 0.3)
    t = np.full(wl.size, 0.2)
    assert domain_points(wl, r, t).sum() == wl.size
    t[: wl.size - MIN_DOMAIN_WAVELENGTHS + 1] = np.nan  # one point fewer than needed stays finite
    assert domain_points(wl, r, t) is None
    assert domain_points(np.arange(400.0, 1001.0, 5.0), np.ones(121), np.ones(121)) is None  # a VNIR instrument
