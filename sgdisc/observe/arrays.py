"""ALMA antenna configurations (shipped from casadata, see sgdisc/data/alma/PROVENANCE).

Names: ``C40-1`` ... ``C40-9`` (Cycle 4, 40 antennas; C40-8 is Hall et al. 2016's ch. 7 array),
``C43-1`` ... ``C43-10`` (Cycle 11), or any shipped file stem such as ``alma.cycle12.5``.
Positions are local tangent-plane (x east, y north, z up) metres (``coordsys=LOC``).
"""

from __future__ import annotations

import dataclasses
import functools
import os

import numpy as np

__all__ = ["ALMA_LATITUDE_DEG", "AntennaConfig", "load_config", "available_configs", "baseline_enu"]

ALMA_LATITUDE_DEG = -23.029167  # array centre, -23 d 01' 45" (ALMA Technical Handbook)
_DATA = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "alma")


@dataclasses.dataclass(frozen=True, eq=False)
class AntennaConfig:
    """An antenna configuration: ENU positions [m] (n_ant, 3), diameters [m], pad names."""

    name: str
    enu_m: np.ndarray
    diameter_m: np.ndarray
    pads: tuple

    @property
    def n_antennas(self) -> int:
        return int(self.enu_m.shape[0])

    @property
    def n_baselines(self) -> int:
        return self.n_antennas * (self.n_antennas - 1) // 2

    def baseline_lengths_m(self) -> np.ndarray:
        b = baseline_enu(self.enu_m)
        return np.sqrt(np.sum(b**2, axis=-1))


def available_configs() -> list:
    """Names accepted by :func:`load_config`."""
    stems = sorted(f[:-4] for f in os.listdir(_DATA) if f.endswith(".cfg"))
    return [f"C40-{i}" for i in range(1, 10)] + [f"C43-{i}" for i in range(1, 11)] + stems


def _resolve(name: str) -> str:
    key = str(name).strip()
    up = key.upper()
    if up.startswith("C40-") and up[4:].isdigit() and 1 <= int(up[4:]) <= 9:
        return f"alma.cycle4.{int(up[4:])}"
    if up.startswith("C43-") and up[4:].isdigit() and 1 <= int(up[4:]) <= 10:
        return f"alma.cycle11.{int(up[4:])}"
    stem = key[:-4] if key.endswith(".cfg") else key
    if os.path.exists(os.path.join(_DATA, stem + ".cfg")):
        return stem
    raise ValueError(
        f"array: unknown ALMA configuration {name!r}; use C40-1..C40-9, C43-1..C43-10 or one of "
        f"{', '.join(sorted(f[:-4] for f in os.listdir(_DATA) if f.endswith('.cfg')))}"
    )


@functools.lru_cache(maxsize=64)
def load_config(name: str) -> AntennaConfig:
    """Read a shipped configuration file (``x y z diam pad`` rows, LOC frame)."""
    stem = _resolve(name)
    rows, pads = [], []
    with open(os.path.join(_DATA, stem + ".cfg")) as fh:
        for line in fh:
            s = line.strip()
            if not s or s.startswith("#"):
                if "coordsys" in s and "LOC" not in s:
                    raise ValueError(f"{stem}: only coordsys=LOC files are supported")
                continue
            parts = s.split()
            rows.append([float(p) for p in parts[:4]])
            pads.append(parts[4] if len(parts) > 4 else str(len(pads)))
    arr = np.asarray(rows)
    return AntennaConfig(name=stem, enu_m=arr[:, :3], diameter_m=arr[:, 3], pads=tuple(pads))


def baseline_enu(enu_m: np.ndarray) -> np.ndarray:
    """Baseline vectors x_ant2 - x_ant1 for all pairs ant1 < ant2 (CASA MS order) [m], (n_bl, 3)."""
    i, j = np.triu_indices(enu_m.shape[0], k=1)
    return enu_m[j] - enu_m[i]
