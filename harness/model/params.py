"""Leaf slab parameters: validated arrays of physical numbers, nothing else.

Everything that reaches a POV-Ray scene passes through :class:`LeafParams`, which
accepts only finite real numbers inside documented bounds, so that no text from a
user can end up in scene description language.
:func:`harness.io.params_csv.read_params_csv` reads them from a CSV file,
refusing anything but plain decimal numbers.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

__all__ = [
    "LeafParams",
    "MAX_ABS_ASYMMETRY",
    "MAX_OPTICAL_THICKNESS",
    "PARAM_COLUMNS",
    "ParameterError",
]

#: Largest optical thickness (sigma_t * d, unitless) accepted.  With the default
#: media sampling, R is 1.0e-3 low at tau 20 (benchmarks/media_convergence.py)
#: and 4.6e-3 at tau 50, which with half-float rounding breaks the 0.5% budget;
#: tests/test_single_scattering_render.py validates tau <= 10.
MAX_OPTICAL_THICKNESS = 20.0
#: Largest |g|.  Henyey-Greenstein tends to a delta function as |g| -> 1, where
#: POV-Ray's phase function divides 0 by 0.
MAX_ABS_ASYMMETRY = 0.99


#: Columns of a parameter CSV; ``thickness`` may be left out (default 1).
PARAM_COLUMNS = ("sigma_a", "sigma_s", "g", "thickness")


class ParameterError(ValueError):
    """A leaf parameter is not a finite number inside its documented bounds.

    ``index`` is the position of the first offending parameter set, where one is at fault.
    """

    def __init__(self, message: str, index: int | None = None):
        super().__init__(message)
        self.index = index


@dataclass(frozen=True)
class LeafParams:
    """N homogeneous leaf slabs.

    Attributes
    ----------
    sigma_a, sigma_s : absorption and scattering coefficients, 1/length.
    g : Henyey-Greenstein asymmetry parameter (mean scattering cosine), unitless.
    thickness : slab thickness, same length unit as the coefficients.

    Scalars broadcast against arrays; every attribute ends up a float64 array of
    shape (N,).
    """

    sigma_a: np.ndarray
    sigma_s: np.ndarray
    g: np.ndarray
    thickness: np.ndarray

    def __init__(self, sigma_a, sigma_s, g=0.0, thickness=1.0):
        fields = {
            "sigma_a": _as_real_array("sigma_a", sigma_a),
            "sigma_s": _as_real_array("sigma_s", sigma_s),
            "g": _as_real_array("g", g),
            "thickness": _as_real_array("thickness", thickness),
        }
        try:
            shape = np.broadcast_shapes(*(v.shape for v in fields.values()))
        except ValueError as err:
            shapes = {k: v.shape for k, v in fields.items()}
            raise ParameterError(f"parameter shapes do not broadcast: {shapes}") from err
        for name, value in fields.items():
            # a copy of each field at the common shape (a scalar filled in, np.broadcast_to only
            # for other shapes: the forward model builds three of these per evaluation)
            if value.shape == shape:
                value = np.array(value, dtype=np.float64).reshape(-1)
            elif value.ndim == 0:
                value = np.full(shape, value, dtype=np.float64).reshape(-1)
            else:
                value = np.array(np.broadcast_to(value, shape), dtype=np.float64).reshape(-1)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        self._check_bounds()

    def _check_bounds(self):
        if (self.sigma_a.min() >= 0.0 and self.sigma_s.min() >= 0.0 and self.thickness.min() > 0.0
                and np.abs(self.g).max() <= MAX_ABS_ASYMMETRY
                and self.optical_thickness.max() <= MAX_OPTICAL_THICKNESS):
            return  # every field finite (checked before) and in bounds: the usual case, in five reductions
        for name in ("sigma_a", "sigma_s"):
            _require(name, getattr(self, name), getattr(self, name) >= 0.0, "must be >= 0")
        _require("thickness", self.thickness, self.thickness > 0.0, "must be > 0")
        _require(
            "g",
            self.g,
            np.abs(self.g) <= MAX_ABS_ASYMMETRY,
            f"must lie in [-{MAX_ABS_ASYMMETRY}, {MAX_ABS_ASYMMETRY}]",
        )
        tau = self.optical_thickness
        _require(
            "optical thickness (sigma_a + sigma_s) * thickness",
            tau,
            tau <= MAX_OPTICAL_THICKNESS,
            f"must be <= {MAX_OPTICAL_THICKNESS}",
        )

    @property
    def optical_thickness(self) -> np.ndarray:
        """Total optical thickness tau = (sigma_a + sigma_s) * thickness, unitless."""
        return (self.sigma_a + self.sigma_s) * self.thickness

    @property
    def albedo(self) -> np.ndarray:
        """Single-scattering albedo sigma_s / (sigma_a + sigma_s), 0 where both are 0, unitless."""
        sigma_t = self.sigma_a + self.sigma_s
        return np.divide(self.sigma_s, sigma_t, out=np.zeros_like(sigma_t), where=sigma_t > 0)

    @property
    def absorption_depth(self) -> np.ndarray:
        """Absorption optical thickness sigma_a * thickness, unitless."""
        return self.sigma_a * self.thickness

    @property
    def scattering_depth(self) -> np.ndarray:
        """Scattering optical thickness sigma_s * thickness, unitless."""
        return self.sigma_s * self.thickness

    def __len__(self):
        return self.sigma_a.size

    def __getitem__(self, index) -> "LeafParams":
        return LeafParams(
            self.sigma_a[index], self.sigma_s[index], self.g[index], self.thickness[index]
        )


def _as_real_array(name, value) -> np.ndarray:
    """Float array from real numbers only; strings, bools, complex and objects are refused."""
    if isinstance(value, (str, bytes)):
        raise ParameterError(f"{name} must be a number, got text {value!r}")
    if type(value) is float or (isinstance(value, np.ndarray) and value.dtype == np.float64):
        # the forward model's own calls: nothing to scan or convert (LeafParams copies it)
        return _nonempty_finite(name, np.asarray(value))
    array = np.asarray(value, dtype=object) if not isinstance(value, np.ndarray) else value
    if array.dtype == object:
        flat = array.reshape(-1)
        for item in flat:
            if isinstance(item, (bool, np.bool_)) or not isinstance(item, numbers.Real):
                raise ParameterError(f"{name} must contain real numbers only, got {item!r}")
        try:
            array = flat.astype(np.float64).reshape(array.shape)
        except OverflowError:
            raise ParameterError(f"{name} holds a number too large for a float") from None
    elif not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise ParameterError(f"{name} must be real numbers, got dtype {array.dtype}")
    return _nonempty_finite(name, array.astype(np.float64))


def _nonempty_finite(name, array: np.ndarray) -> np.ndarray:
    """``array`` if it holds values, all finite, else a ParameterError naming the first that is not."""
    if array.size == 0:
        raise ParameterError(f"{name} is empty")
    if not np.isfinite(array).all():
        bad = np.flatnonzero(~np.isfinite(array.reshape(-1)))
        raise ParameterError(
            f"{name} must be finite, got {array.reshape(-1)[bad[0]]!r} at index {int(bad[0])}"
        )
    return array


def _require(name, values, ok, rule):
    if not ok.all():
        index = int(np.flatnonzero(~ok)[0])
        raise ParameterError(
            f"{name} {rule}; got {float(values[index])!r} at index {index}", index
        )
