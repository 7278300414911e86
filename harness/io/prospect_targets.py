"""Embedded default targets: PROSPECT-D leaves from the ``prosail`` package.

Nothing outside the repository is needed: ``prosail`` (PyPI, 2.0.5, pure Python
with ``numba``; its absorption spectra ship inside the package) computes
directional-hemispherical reflectance and transmittance at 400-2500 nm, 1 nm.
:func:`prospect_leaf` is one reference leaf; :func:`prospect_leaves` a fixed,
seeded set with biochemistry spread over typical ranges, so that means and
standard deviations over a "leaf set" exist without measured data.

Reference: Féret et al. (2017), PROSPECT-D: Towards modeling leaf optical
properties through a complete lifecycle. Remote Sensing of Environment 193, 204-215.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

from harness.io.spectra import Spectra

__all__ = [
    "LEAF_SET_RANGES",
    "LEAF_SET_SEED",
    "REFERENCE_LEAF",
    "prospect_leaf",
    "prospect_leaves",
    "prospect_spectra",
]

#: The reference leaf: structure N, chlorophyll a+b (ug/cm2), carotenoids (ug/cm2),
#: brown pigments (-), equivalent water thickness (cm), dry matter (g/cm2), anthocyanins (ug/cm2).
REFERENCE_LEAF = {"n": 1.5, "cab": 40.0, "car": 8.0, "cbrown": 0.0, "cw": 0.01, "cm": 0.009, "ant": 1.0}

#: Ranges of the seeded leaf set (uniform draws).
LEAF_SET_RANGES = {
    "n": (1.2, 2.2),
    "cab": (15.0, 70.0),
    "car": (3.0, 15.0),
    "cbrown": (0.0, 0.0),
    "cw": (0.004, 0.025),
    "cm": (0.002, 0.012),
    "ant": (0.0, 3.0),
}
LEAF_SET_SEED = 2022


def prospect_spectra(sample_id: str = "prospect-d-reference", **leaf) -> Spectra:
    """PROSPECT-D R and T (400-2500 nm, 1 nm) of one leaf; missing keys from :data:`REFERENCE_LEAF`."""
    import prosail

    unknown = set(leaf) - set(REFERENCE_LEAF)
    if unknown:
        raise ValueError(f"unknown PROSPECT-D parameter(s) {sorted(unknown)}; expected {sorted(REFERENCE_LEAF)}")
    values = {**REFERENCE_LEAF, **leaf}
    wavelength, reflectance, transmittance = prosail.run_prospect(
        values["n"], values["cab"], values["car"], values["cbrown"], values["cw"], values["cm"],
        ant=values["ant"], prospect_version="D",
    )
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (wavelength, reflectance, transmittance)]
    for array in arrays:
        array.flags.writeable = False
    source = "prosail.run_prospect (PROSPECT-D): " + ", ".join(f"{k}={v:g}" for k, v in values.items())
    metadata = {f"prospect_{k}": float(v) for k, v in values.items()}
    return Spectra(*arrays, sample_id=sample_id, source=source, metadata=MappingProxyType(metadata))


def prospect_leaf() -> Spectra:
    """The reference PROSPECT-D leaf (:data:`REFERENCE_LEAF`)."""
    return prospect_spectra()


def prospect_leaves(count: int = 28, seed: int = LEAF_SET_SEED) -> list[Spectra]:
    """``count`` PROSPECT-D leaves, biochemistry drawn uniformly from :data:`LEAF_SET_RANGES`."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    rng = np.random.default_rng(seed)
    draws = {k: rng.uniform(lo, hi, count) for k, (lo, hi) in LEAF_SET_RANGES.items()}
    return [
        prospect_spectra(f"prospect-d-{i:03d}", **{k: float(v[i]) for k, v in draws.items()})
        for i in range(count)
    ]
