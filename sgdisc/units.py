"""Unit handling at the public boundary: astropy Quantities or documented plain units in,
validated float64 numpy arrays in cgs out. Nothing here is used inside jitted code.
"""

from __future__ import annotations

import numpy as np
import astropy.units as u


__all__ = ["to_value", "validate_finite", "validate_positive", "validate_nonnegative"]


def to_value(x, unit: u.UnitBase, name: str, *, equivalencies=None) -> np.ndarray:
    """Convert ``x`` (a float, array or astropy Quantity) to a float64 array in ``unit``.

    Plain numbers are taken to be in ``unit`` already. A Quantity of incompatible
    dimension raises ``ValueError`` naming the parameter.
    """
    if isinstance(x, u.Quantity):
        try:
            val = x.to_value(unit, equivalencies=equivalencies or [])
        except u.UnitConversionError as exc:
            raise ValueError(f"{name}: cannot convert {x.unit} to {unit} ({exc})") from None
    else:
        try:
            val = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a number or a Quantity in {unit}, got {x!r}") from None
    return np.asarray(val, dtype=np.float64)


def validate_finite(val: np.ndarray, name: str) -> np.ndarray:
    if not np.all(np.isfinite(val)):
        raise ValueError(f"{name} must be a finite number")
    return val


def validate_positive(val: np.ndarray, name: str) -> np.ndarray:
    validate_finite(val, name)
    if np.any(val <= 0):
        raise ValueError(f"{name} must be positive (got min {np.min(val):g})")
    return val


def validate_nonnegative(val: np.ndarray, name: str) -> np.ndarray:
    validate_finite(val, name)
    if np.any(val < 0):
        raise ValueError(f"{name} must be >= 0 (got min {np.min(val):g})")
    return val

