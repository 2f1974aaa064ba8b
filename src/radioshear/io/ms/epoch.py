"""Measurement Set constants and the UTC of a track (see :mod:`radioshear.io.ms`)."""

from __future__ import annotations

import warnings

import numpy as np

from ...config import TelescopeConfig
from ...constants import EARTH_ROTATION_RATE
from ...telescope import load_layout

__all__ = ["REFERENCE_EPOCH_UTC", "TELESCOPE_NAME", "CORRELATIONS", "STOKES",
           "track_middle_mjd_s"]

#: The UTC instant (ISO 8601) after which the middle of every written track is placed.
REFERENCE_EPOCH_UTC = "2000-01-01T00:00:00"
#: ``OBSERVATION.TELESCOPE_NAME`` of every written MS.
TELESCOPE_NAME = "SKA-Mid"
#: Correlations written: Stokes I only (casacore ``Stokes::I`` = 1).
CORRELATIONS = ("I",)

#: casacore ``Stokes::StokesTypes`` codes of the correlations radioshear can read.
STOKES = {"I": 1, "Q": 2, "U": 3, "V": 4, "RR": 5, "RL": 6, "LR": 7, "LL": 8,
           "XX": 9, "XY": 10, "YX": 11, "YY": 12}
_SECONDS_PER_DAY = 86400.0


def _last_rad(mjd_utc: float, lon_deg: float) -> float:
    """Local apparent sidereal time (rad) at UTC ``mjd_utc`` and east longitude ``lon_deg``."""
    import astropy.units as u
    from astropy.time import Time
    from astropy.utils import iers
    from astropy.utils.exceptions import AstropyWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AstropyWarning)
        warnings.simplefilter("ignore", UserWarning)
        with iers.conf.set_temp("auto_download", False):
            t = Time(mjd_utc, format="mjd", scale="utc")
            try:
                lst = t.sidereal_time("apparent", longitude=lon_deg * u.deg)
            except (iers.IERSRangeError, ValueError):  # outside the bundled table: UT1 = UTC
                t.delta_ut1_utc = 0.0
                lst = t.sidereal_time("apparent", longitude=lon_deg * u.deg)
    return float(lst.to_value(u.rad))


def _apparent_ra_rad(ra_rad: float, dec_rad: float, mjd_utc: float) -> float:
    """Apparent (true equator and equinox of date, with aberration) RA of a J2000 direction."""
    import astropy.units as u
    from astropy.coordinates import FK5, TETE
    from astropy.time import Time
    from astropy.utils import iers
    from astropy.utils.exceptions import AstropyWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AstropyWarning)
        warnings.simplefilter("ignore", UserWarning)
        with iers.conf.set_temp("auto_download", False):
            t = Time(mjd_utc, format="mjd", scale="utc")
            c = FK5(ra=ra_rad * u.rad, dec=dec_rad * u.rad, equinox="J2000")
            try:
                app = c.transform_to(TETE(obstime=t))
            except (iers.IERSRangeError, ValueError):  # outside the bundled table: UT1 = UTC
                t.delta_ut1_utc = 0.0
                app = c.transform_to(TETE(obstime=t))
    return float(app.ra.to_value(u.rad))


def track_middle_mjd_s(ra_rad: float, dec_rad: float, telescope: TelescopeConfig) -> float:
    """UTC of the middle of the track of a pointing at ``(ra_rad, dec_rad)``, MJD seconds.

    The first instant after :data:`REFERENCE_EPOCH_UTC` (to within the last Newton step) at
    which the local apparent sidereal time at the array equals ``α_app + H_mid``: ``α_app``
    is the apparent right ascension of date of the J2000 direction (precession, nutation,
    annual aberration) and
    ``H_mid = (hour_angle_start_h + duration_h / 2) * 3600 s * Ω_earth`` the simulator's
    hour angle at ``time_s = 0`` (:func:`radioshear.telescope.hour_angles`).  casacore's
    ``mscal.HA()`` of the written MS then reproduces the simulator's hour angles to a few
    arcseconds.

    Parameters
    ----------
    ra_rad, dec_rad : float
        Phase centre, J2000, radians.
    telescope : TelescopeConfig

    Returns
    -------
    float
        Modified Julian Date of the middle of the track, in seconds (the MS ``TIME`` unit).
    """
    from astropy.time import Time

    layout = load_layout(telescope.layout)
    ha_mid = (telescope.hour_angle_start_h + 0.5 * telescope.duration_h) * 3600.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mjd = float(Time(REFERENCE_EPOCH_UTC, format="isot", scale="utc").mjd)
    rate = EARTH_ROTATION_RATE * _SECONDS_PER_DAY  # rad of sidereal time per day of UTC
    two_pi = 2.0 * np.pi
    target = float(ra_rad) + ha_mid * EARTH_ROTATION_RATE
    mjd += ((target - _last_rad(mjd, layout.lon_deg)) % two_pi) / rate
    target = _apparent_ra_rad(float(ra_rad), float(dec_rad), mjd) + ha_mid * EARTH_ROTATION_RATE
    for _ in range(3):  # Newton steps on the (nearly linear) sidereal time
        err = (target - _last_rad(mjd, layout.lon_deg) + np.pi) % two_pi - np.pi
        mjd += err / rate
    return mjd * _SECONDS_PER_DAY

