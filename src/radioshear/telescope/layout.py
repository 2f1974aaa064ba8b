"""Array layouts: the shipped SKA-Mid AA4 files and user-supplied ones.

Two layouts ship inside the package (``radioshear/telescope/data``), each with its
provenance in its header comment lines:

``"ska_mid_aa4"`` (default)
    ``ska_mid_aa4_layout.csv``: the 197-dish SKA-Mid layout of ska-sdp-datamodels
    (``ska1mid.cfg``), the one the reference's DeepShape simulations used; ECEF and local
    ENU positions, names and diameters (64 MeerKAT 13.5 m + 133 SKA 15 m).
``"ska_mid_aa4_ost_2.3.1"``
    ``ska_mid_aa4_ost_array_config_2.3.1_enu.csv``: the newer ska-ost-array-config 2.3.1
    AA4 layout, ENU only; dish names and diameters are assigned by row order
    (rows 0-63 MeerKAT 13.5 m, 64-196 SKA 15 m), as its header describes.

A path to a CSV file with at least the columns ``east_m, north_m, up_m`` (``#`` comments
allowed; optional ``name``, ``diameter_m``) is accepted too.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
from importlib import resources
from pathlib import Path

import numpy as np

from ..constants import SKA_MID_HEIGHT_M, SKA_MID_LAT_DEG, SKA_MID_LON_DEG
from ..errors import ConfigError, LayoutError

__all__ = ["Layout", "LAYOUTS", "load_layout"]

#: Shipped layouts: name -> file in ``radioshear/telescope/data``.
LAYOUTS = {
    "ska_mid_aa4": "ska_mid_aa4_layout.csv",
    "ska_mid_aa4_ost_2.3.1": "ska_mid_aa4_ost_array_config_2.3.1_enu.csv",
}

_REQUIRED = ("east_m", "north_m", "up_m")
_N_MEERKAT = 64  # rows 0-63 of the OST layout are the MeerKAT dishes


@dataclasses.dataclass(frozen=True, eq=False)
class Layout:
    """An array layout in local East-North-Up coordinates about the array centre.

    Attributes
    ----------
    name : str
        Layout name or file path.
    names : tuple of str
        Dish names, length ``n_dishes``.
    diameter_m : ndarray, shape (n_dishes,), float64, metres
    enu_m : ndarray, shape (n_dishes, 3), float64, metres
        Local East, North, Up of each dish relative to the array centre.
    lon_deg, lat_deg, height_m : float
        WGS84 geodetic array centre.
    provenance : str
        The header comment lines of the file.
    """

    name: str
    names: tuple
    diameter_m: np.ndarray
    enu_m: np.ndarray
    lon_deg: float = SKA_MID_LON_DEG
    lat_deg: float = SKA_MID_LAT_DEG
    height_m: float = SKA_MID_HEIGHT_M
    provenance: str = ""

    @property
    def n_dishes(self) -> int:
        return len(self.names)

    @property
    def n_baselines(self) -> int:
        return self.n_dishes * (self.n_dishes - 1) // 2

    def baseline_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """Antenna index pairs ``(ant1, ant2)`` with ``ant1 < ant2``, CASA order.

        Returns
        -------
        ant1, ant2 : ndarray, shape (n_baselines,), int32
        """
        a1, a2 = np.triu_indices(self.n_dishes, k=1)
        return a1.astype(np.int32), a2.astype(np.int32)

    def itrf_m(self) -> np.ndarray:
        """Geocentric ITRF (ECEF) positions, shape (n_dishes, 3), metres, via astropy."""
        import astropy.units as u
        from astropy.coordinates import EarthLocation

        centre = EarthLocation.from_geodetic(
            self.lon_deg * u.deg, self.lat_deg * u.deg, self.height_m * u.m
        )
        c0 = np.array([centre.x.to_value(u.m), centre.y.to_value(u.m), centre.z.to_value(u.m)])
        lon, lat = np.deg2rad(self.lon_deg), np.deg2rad(self.lat_deg)
        # ENU -> ECEF rotation (columns: east, north, up unit vectors in ECEF)
        east = np.array([-np.sin(lon), np.cos(lon), 0.0])
        north = np.array([-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)])
        up = np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
        rot = np.stack([east, north, up], axis=1)
        return c0 + self.enu_m @ rot.T


def _parse(text: str, source: str) -> tuple[list[dict], str]:
    lines = text.splitlines()
    header = "\n".join(ln for ln in lines if ln.startswith("#"))
    body = [ln for ln in lines if ln.strip() and not ln.startswith("#")]
    if not body:
        raise LayoutError(f"layout file {source}: no data rows (expected a CSV header line)")
    reader = csv.DictReader(io.StringIO("\n".join(body)))
    fields = reader.fieldnames or []
    missing = [c for c in _REQUIRED if c not in fields]
    if missing:
        raise LayoutError(
            f"layout file {source}: missing column(s) {', '.join(missing)} "
            f"(expected at least {', '.join(_REQUIRED)}; found {', '.join(fields)})"
        )
    rows = list(reader)
    if len(rows) < 2:
        raise LayoutError(f"layout file {source}: {len(rows)} dish(es); need at least 2")
    return rows, header


@functools.lru_cache(maxsize=8)
def load_layout(name: str = "ska_mid_aa4") -> Layout:
    """Load a shipped layout by name, or a CSV file by path.

    Parameters
    ----------
    name : str
        One of :data:`LAYOUTS`, or a path to a CSV file (see module docstring).

    Raises
    ------
    ConfigError
        ``name`` is neither a shipped layout nor an existing file.
    LayoutError
        The file is malformed (missing columns, non-numeric values, duplicate positions).
    """
    if name in LAYOUTS:
        text = resources.files(__package__).joinpath("data", LAYOUTS[name]).read_text("utf-8")
        source = f"{LAYOUTS[name]} (shipped)"
    else:
        path = Path(name)
        if not path.is_file():
            raise ConfigError(
                "telescope.layout", name, f"one of {sorted(LAYOUTS)} or an existing CSV file"
            )
        try:
            text = path.read_text("utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise LayoutError(f"layout file {path}: cannot be read ({exc})") from None
        source = str(path)
    rows, header = _parse(text, source)
    try:
        enu = np.array([[float(r[c]) for c in _REQUIRED] for r in rows], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LayoutError(f"layout file {source}: non-numeric position ({exc})") from None
    if not np.all(np.isfinite(enu)):
        raise LayoutError(f"layout file {source}: non-finite position")
    if len(np.unique(np.round(enu, 3), axis=0)) != len(enu):
        raise LayoutError(f"layout file {source}: two dishes share a position")
    n = len(rows)
    if "name" in rows[0] and rows[0]["name"]:
        names = tuple(r["name"] for r in rows)
    else:
        names = tuple(f"M{i:03d}" if i < _N_MEERKAT else f"SKA{i - _N_MEERKAT + 1:03d}"
                      for i in range(n))
    if "diameter_m" in rows[0] and rows[0]["diameter_m"]:
        try:
            diam = np.array([float(r["diameter_m"]) for r in rows])
        except ValueError as exc:
            raise LayoutError(f"layout file {source}: non-numeric diameter ({exc})") from None
    else:
        diam = np.array([13.5 if i < _N_MEERKAT else 15.0 for i in range(n)])
    if np.any(diam <= 0):
        raise LayoutError(f"layout file {source}: dish diameters must be positive")
    enu.setflags(write=False)
    diam.setflags(write=False)
    return Layout(name=name, names=names, diameter_m=diam, enu_m=enu, provenance=header)
