"""Source catalogues in and shape catalogues out, for a field measured from a Measurement Set.

Input (:func:`read_source_catalogue`): a FITS table, one row per source, with ``ra_deg``
and ``dec_deg`` (J2000, degrees) and, optionally, ``flux_jy`` with ``scale_arcsec`` (the
exponential scale length α) or ``hlr_arcsec`` (α = hlr / 1.678): the round seed models of
:func:`radioshear.methods.lensfit.fit_field`.  Or RadioLensfit2's text catalogue
(``read_catalog.c``): one source per line, ``SNR l m flux scale [e1 e2]`` with ``l, m``
direction cosines about the phase centre (l East, m North), the flux in µJy and its
scale length α in arcsec; converted here (flux to Jy; positions to (RA, Dec) with the
MS's phase centre; α to radioshear's, ``α / sqrt(1 - |e|²)``, when e is given).

Output (:func:`write_shape_catalogue`): a FITS table with ``ra_deg``, ``dec_deg``,
``flux_jy`` (the method's fitted flux) and, per method, ``e1_<m>``, ``e2_<m>``,
``e1_err_<m>``, ``e2_err_<m>``, ``flag_<m>`` (0 = good).  The header states the
ellipticity convention (``ELLCONV``): by default radioshear's g, the reduced shear of
GalSim's ``Shear(g1, g2)``, angles from +x (West) towards +y (North)
(:mod:`radioshear.conventions`); on request RadioLensfit2's e = ``(g1, -g2)`` (angles from
l, East, towards m, North).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError

__all__ = ["read_source_catalogue", "write_shape_catalogue", "ELLIPTICITY_CONVENTION",
           "CONVENTIONS"]

#: The header's ``ELLCONV`` per output convention (one FITS card: ≤ 68 characters).
CONVENTIONS = {
    "radioshear": "g, reduced shear; angle from +x West to +y North; RL2 e=(g1,-g2)",
    "radiolensfit2": "RadioLensfit2 e=(g1,-g2): angle from l East to m North",
    "radec": "celestial e=(g1,-g2): angle from +RA (East) to +Dec (North)",
}
ELLIPTICITY_CONVENTION = CONVENTIONS["radioshear"]


def read_source_catalogue(path, *, phase_centre=None) -> dict:
    """``ra_rad``, ``dec_rad`` (n,) and, when the table has them, ``flux_jy`` and
    ``scale_arcsec`` (n,) of a source catalogue (module docstring).

    ``phase_centre`` ``(ra, dec)`` (radians) places a RadioLensfit2 text catalogue's
    ``l, m``; a FITS file is recognised by its first bytes, anything else is read as text.

    Raises
    ------
    DataError
        The file is missing or not a FITS table, lacks ``ra_deg``/``dec_deg``, has no rows,
        or has values that are not finite (or fluxes/sizes not positive).
    """
    from astropy.table import Table

    from ..constants import EXPONENTIAL_HLR_PER_SCALE

    path = Path(path)
    if path.is_file() and not _is_fits(path):
        return _radiolensfit2_catalogue(path, phase_centre)
    try:
        t = Table.read(path, format="fits")
    except (OSError, ValueError, TypeError) as exc:
        raise DataError(f"{path}: not a readable FITS table ({exc})") from None
    missing = [c for c in ("ra_deg", "dec_deg") if c not in t.colnames]
    if missing:
        raise DataError(f"{path}: the catalogue has no column {', '.join(missing)} "
                        "(expected ra_deg, dec_deg in degrees)")
    if len(t) == 0:
        raise DataError(f"{path}: the catalogue has no rows")
    out = {"ra_rad": np.deg2rad(_finite(t, "ra_deg", path)),
           "dec_rad": np.deg2rad(_finite(t, "dec_deg", path))}
    if np.any(np.abs(out["dec_rad"]) > 0.5 * np.pi):
        raise DataError(f"{path}: column dec_deg has values outside [-90, 90]")
    if "flux_jy" in t.colnames:
        size = ("scale_arcsec" if "scale_arcsec" in t.colnames
                else "hlr_arcsec" if "hlr_arcsec" in t.colnames else None)
        if size is None:
            raise DataError(f"{path}: flux_jy without scale_arcsec or hlr_arcsec (the seed "
                            "models need both a flux and a size)")
        out["flux_jy"] = _finite(t, "flux_jy", path, positive=True)
        scale = _finite(t, size, path, positive=True)
        out["scale_arcsec"] = scale if size == "scale_arcsec" \
            else scale / EXPONENTIAL_HLR_PER_SCALE
    return out


def _is_fits(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(6) == b"SIMPLE"


def _radiolensfit2_catalogue(path: Path, phase_centre) -> dict:
    """RadioLensfit2's ``SNR l m flux[µJy] scale[″] [e1 e2]`` lines (module docstring)."""
    from ..conventions import lm_to_radec, scale_from_radiolensfit

    if phase_centre is None:
        raise DataError(f"{path}: a RadioLensfit2 text catalogue needs the MS's phase centre")
    try:
        v = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise DataError(f"{path}: not a FITS table nor a RadioLensfit2 text catalogue "
                        f"(SNR l m flux scale [e1 e2] per line: {exc})") from None
    if v.shape[0] == 0 or v.shape[1] not in (5, 7) or not np.all(np.isfinite(v)):
        raise DataError(f"{path}: a RadioLensfit2 catalogue has 5 or 7 finite numbers per "
                        f"line (SNR l m flux scale [e1 e2]); found {v.shape[1]} per line")
    if not (np.all(v[:, 3] > 0) and np.all(v[:, 4] > 0)):
        raise DataError(f"{path}: flux (column 4) and scale (column 5) must be positive")
    ra, dec = lm_to_radec(v[:, 1], v[:, 2], *phase_centre)
    scale = v[:, 4] if v.shape[1] == 5 else scale_from_radiolensfit(v[:, 4], v[:, 5], v[:, 6])
    return {"ra_rad": ra, "dec_rad": dec, "flux_jy": v[:, 3] * 1e-6, "scale_arcsec": scale}


def _finite(t, name: str, path: Path, *, positive: bool = False) -> np.ndarray:
    try:
        v = np.asarray(t[name], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DataError(f"{path}: column {name} is not numeric") from None
    if not np.all(np.isfinite(v)) or (positive and not np.all(v > 0)):
        raise DataError(f"{path}: column {name} has values that are not "
                        f"{'positive and ' if positive else ''}finite")
    return v


def write_shape_catalogue(path, *, ra_rad, dec_rad, results: dict, meta: dict,
                          convention: str = "radioshear", extra: dict | None = None) -> Path:
    """Write the shape catalogue (module docstring), atomically.

    Parameters
    ----------
    ra_rad, dec_rad : ndarray, shape (n,)
    results : dict of str -> list of ShapeResult
        Per method name, one result per source (``extra["flux_jy"]`` is the fitted flux).
    meta : dict
        Header keywords (MS path, σ source, ...), besides ``ELLCONV`` and ``METHODS``.
    convention : {"radioshear", "radiolensfit2", "radec"}
        The ellipticity convention of the ``e1_``, ``e2_`` columns
        (:func:`radioshear.conventions.g_to_radiolensfit`; errors are the same in both).
    extra : dict of str -> array_like (n,), optional
        More columns, written after the methods' (a detection catalogue's ``det_*``).
    """
    from astropy.table import Table

    from ..conventions import g_to_radiolensfit
    from ..errors import ConfigError
    from .tables import write_table

    if convention not in CONVENTIONS:
        raise ConfigError("convention", convention, f"one of {tuple(CONVENTIONS)}")

    t = Table()
    t["ra_deg"] = np.rad2deg(np.asarray(ra_rad, float))
    t["dec_deg"] = np.rad2deg(np.asarray(dec_rad, float))
    first = results.get("lensfit", next(iter(results.values())))  # its fitted flux
    t["flux_jy"] = [float(r.extra.get("flux_jy", np.nan)) for r in first]
    for name, res in results.items():
        e1 = np.array([r.e1 for r in res], float)
        e2 = np.array([r.e2 for r in res], float)
        if convention in ("radiolensfit2", "radec"):  # both measure angles from East
            e1, e2 = g_to_radiolensfit(e1, e2)
        t[f"e1_{name}"] = e1
        t[f"e2_{name}"] = e2
        t[f"e1_err_{name}"] = [r.e1_err for r in res]
        t[f"e2_err_{name}"] = [r.e2_err for r in res]
        t[f"flag_{name}"] = np.asarray([int(r.flag) for r in res], np.int64)
    for name, col in (extra or {}).items():
        t[name] = np.asarray(col)
    t.meta["ELLCONV"] = CONVENTIONS[convention]
    t.meta["METHODS"] = ",".join(results)
    t.meta.update({k.upper()[:8]: v for k, v in meta.items()})
    return write_table(path, t)
