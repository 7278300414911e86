"""The PROSPECT-D anchor's inversion (harness.fit.prospect_anchor): held parameters and the
1700-2400 nm refit of water and dry matter."""

from __future__ import annotations

import numpy as np
import pytest

from harness.fit.prospect_anchor import (PARAMETERS, SUBDOMAIN_PARAMETERS, invert_prospect, invert_prospect_subdomain,
                                         prospect_rt)

TRUTH = {"n": 1.6, "cab": 45.0, "car": 9.0, "cbrown": 0.0, "cw": 0.013, "cm": 0.0055, "ant": 0.8}


def _leaf(step=10.0):
    wl = np.arange(400.0, 2451.0, step)
    r, t = prospect_rt(TRUTH, wl)
    return wl, r, t


def test_held_parameters_keep_their_start_exactly():
    wl, r, t = _leaf()
    start = {**TRUTH, "cw": 0.008, "cm": 0.004, "cab": 60.0}
    fit = invert_prospect(wl, r, t, start=start, free=("n", "cw", "cm"))
    for p in set(PARAMETERS) - {"n", "cw", "cm"}:
        assert fit.values[p] == start[p]


def test_unknown_free_parameters_are_refused():
    wl, r, t = _leaf()
    with pytest.raises(ValueError, match="free must name"):
        invert_prospect(wl, r, t, free=("n", "water"))
    with pytest.raises(ValueError, match="free must name"):
        invert_prospect(wl, r, t, free=())


def test_the_subdomain_refit_recovers_water_and_dry_matter_and_keeps_the_pigments():
    """A PROSPECT-D leaf (its own model) started from a wrong whole-spectrum fit: the refit on
    1700-2400 nm finds cw and cm again and leaves the pigments as they were."""
    wl, r, t = _leaf()
    whole = invert_prospect(wl, r, t, start={**TRUTH, "cw": 0.02, "cm": 0.002}, free=("cab",))
    refit = invert_prospect_subdomain(wl, r, t, whole)
    assert set(SUBDOMAIN_PARAMETERS) == {"n", "cw", "cm"}
    assert refit.values["cw"] == pytest.approx(TRUTH["cw"], rel=1e-3)
    assert refit.values["cm"] == pytest.approx(TRUTH["cm"], rel=1e-3)
    for p in ("cab", "car", "ant", "cbrown"):
        assert refit.values[p] == whole.values[p]


def test_no_subdomain_refit_without_the_domain():
    wl = np.arange(400.0, 1001.0, 5.0)
    r, t = prospect_rt(TRUTH, wl)
    assert invert_prospect_subdomain(wl, r, t, invert_prospect(wl, r, t)) is None
