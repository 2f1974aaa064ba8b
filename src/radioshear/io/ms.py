r"""Measurement Set (v2) export and import of one pointing's Stokes-I visibilities.

:func:`write_ms` turns an :class:`~radioshear.observation.Observation` with visibilities into
a standard Measurement Set that WSClean and CASA read; :func:`read_ms` reads one back (or
any MS with Stokes I, XX+YY or RR+LL correlations) and images it exactly as
:func:`~radioshear.observation.observe` does.

What is written
---------------
* MAIN: ``UVW`` (metres, the simulator's ``r[ANTENNA2] - r[ANTENNA1]`` projected, see
  :mod:`radioshear.telescope.uvcoverage`; casacore's ``mscal.UVWJ2000()`` recomputes the
  same from ANTENNA, FIELD and TIME), ``DATA`` (complex64, shape (nchan, ncorr) per row),
  ``FLAG`` all False, ``SIGMA``/``SIGMA_SPECTRUM`` = σ (Jy on each of Re and Im) and
  ``WEIGHT``/``WEIGHT_SPECTRUM`` = 1/σ² (natural; the row values are the channel mean of
  1/σ²).  ``TIME``/``TIME_CENTROID`` are the integration centres (MJD seconds, UTC),
  ``INTERVAL``/``EXPOSURE`` the integration time; one scan, field and spectral window.
* Polarisation: :data:`CORRELATIONS` -- **one correlation, Stokes I** (``CORR_TYPE`` 1), so
  ``SIGMA`` and ``WEIGHT`` are radioshear's σ and 1/σ² with no factor of two anywhere.
  WSClean 3.1 images it with its default ``-pol I``.
* Sign convention.  A Measurement Set pairs ``UVW = r[ANTENNA2] - r[ANTENNA1]`` (casacore's
  own UVW calculation) with ``DATA = Σ I exp(+2πi(ul + vm + w(n-1)))`` -- the RIME's
  ``V_pq = K_p B K_q^H`` with ``u_pq = u_p - u_q = -UVW``, which is what WSClean and CASA
  image.  radioshear's ``V = Σ I exp(-2πi(ul + vm + w(n-1)))`` on the same uvw
  (:mod:`radioshear.conventions`) is therefore written **conjugated** (``DATA = conj V``)
  and conjugated back by :func:`read_ms`.  Written unconjugated, WSClean's image of an
  off-centre point source comes out point-reflected through the phase centre; the tests
  check the orientation and agree with WSClean pixel by pixel.
* ANTENNA: ITRF positions from :meth:`Layout.itrf_m`, names, dish diameters, ALT-AZ mounts;
  FEED: two linear receptors (X, Y) per dish; FIELD: the phase centre ``(ra, dec)``, J2000;
  SPECTRAL_WINDOW: the channels of the :class:`~radioshear.config.TelescopeConfig` (TOPO);
  OBSERVATION: ``TELESCOPE_NAME`` = :data:`TELESCOPE_NAME`; PROCESSOR and HISTORY: one
  row; POINTING, STATE, FLAG_CMD: empty (``default_ms``).  No SOURCE table
  (``FIELD.SOURCE_ID`` = -1).

Time
----
The simulator has the pointing at hour angle ``H_mid = (hour_angle_start_h + duration_h/2)``
(sidereal-rate hours) at the middle of the track (``time_s = 0``); with the default track
that is transit, ``H_mid = 0``.  The middle of the track is put at the first UTC instant
after :data:`REFERENCE_EPOCH_UTC` at which the local apparent sidereal time at the array's
longitude (:class:`~radioshear.telescope.Layout`, 21.443803° E) equals ``α_app + H_mid``,
``α_app`` the apparent right ascension of date of the J2000 phase centre
(:func:`track_middle_mjd_s`).  The MS's TIME, antenna positions and phase centre then
reproduce the simulation's hour angles, and casacore recomputes its UVW from them to 1e-4 of
their length (the simulator ignores precession, nutation and aberration).  The epoch is
2000 January 1 so that J2000 and the apparent coordinates of date differ by tens of
arcseconds rather than by the 0.4° of precession to 2030, and so that astropy's bundled
IERS-B table covers the date (no download, no "dubious year" leap-second warnings).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
import warnings
from pathlib import Path

import numpy as np
from casacore import tables as ct

from ..config import ImagingConfig, TelescopeConfig
from ..constants import EARTH_ROTATION_RATE
from ..errors import MeasurementSetError
from ..imaging import grid_image, imaging_weights, noise_rms, psf_image
from ..imaging.gridder import PointingGridder
from ..observation.record import Observation, Visibilities
from ..telescope import load_layout

__all__ = ["write_ms", "read_ms", "REFERENCE_EPOCH_UTC", "TELESCOPE_NAME", "CORRELATIONS",
           "track_middle_mjd_s"]

#: The UTC instant (ISO 8601) after which the middle of every written track is placed.
REFERENCE_EPOCH_UTC = "2000-01-01T00:00:00"
#: ``OBSERVATION.TELESCOPE_NAME`` of every written MS.
TELESCOPE_NAME = "SKA-Mid"
#: Correlations written: Stokes I only (casacore ``Stokes::I`` = 1).
CORRELATIONS = ("I",)

#: casacore ``Stokes::StokesTypes`` codes of the correlations radioshear can read.
_STOKES = {"I": 1, "Q": 2, "U": 3, "V": 4, "RR": 5, "RL": 6, "LR": 7, "LL": 8,
           "XX": 9, "XY": 10, "YX": 11, "YY": 12}
_SECONDS_PER_DAY = 86400.0

_MAIN_REQUIRED = ("UVW", "ANTENNA1", "ANTENNA2", "TIME", "FLAG", "FIELD_ID", "DATA_DESC_ID")
_SUBTABLE_COLUMNS = {
    "SPECTRAL_WINDOW": ("CHAN_FREQ", "NUM_CHAN"),
    "DATA_DESCRIPTION": ("SPECTRAL_WINDOW_ID", "POLARIZATION_ID"),
    "POLARIZATION": ("CORR_TYPE", "NUM_CORR"),
    "FIELD": ("PHASE_DIR",),
}


# -- time -------------------------------------------------------------------------------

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


# -- writing ----------------------------------------------------------------------------

def _sigma_per_channel(sigma: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """σ of a (nrow,) or (nrow, nchan) array as a (nrow, nchan) float64 array."""
    sigma = np.asarray(sigma, dtype=np.float64)
    return np.broadcast_to(sigma[:, None] if sigma.ndim == 1 else sigma, shape)


def _put_subtables(tmp: str, obs: Observation, telescope: TelescopeConfig, times: np.ndarray,
                   nchan: int, ncorr: int) -> None:
    vis = obs.visibilities
    layout = load_layout(telescope.layout)
    n_ant = layout.n_dishes
    interval = float(telescope.integration_s)
    t0, t1 = float(times.min()) - 0.5 * interval, float(times.max()) + 0.5 * interval
    t_mid = 0.5 * (t0 + t1)

    with ct.table(f"{tmp}/ANTENNA", readonly=False, ack=False) as t:
        t.addrows(n_ant)
        t.putcol("NAME", list(layout.names))
        t.putcol("STATION", list(layout.names))
        t.putcol("TYPE", ["GROUND-BASED"] * n_ant)
        t.putcol("MOUNT", ["ALT-AZ"] * n_ant)
        t.putcol("POSITION", layout.itrf_m())
        t.putcol("OFFSET", np.zeros((n_ant, 3)))
        t.putcol("DISH_DIAMETER", np.asarray(layout.diameter_m, dtype=np.float64))
        t.putcol("FLAG_ROW", np.zeros(n_ant, bool))

    with ct.table(f"{tmp}/FEED", readonly=False, ack=False) as t:
        t.addrows(n_ant)
        t.putcol("ANTENNA_ID", np.arange(n_ant, dtype=np.int32))
        t.putcol("FEED_ID", np.zeros(n_ant, np.int32))
        t.putcol("SPECTRAL_WINDOW_ID", np.full(n_ant, -1, np.int32))
        t.putcol("TIME", np.full(n_ant, t_mid))
        t.putcol("INTERVAL", np.full(n_ant, t1 - t0))
        t.putcol("NUM_RECEPTORS", np.full(n_ant, 2, np.int32))
        t.putcol("BEAM_ID", np.full(n_ant, -1, np.int32))
        t.putcol("BEAM_OFFSET", np.zeros((n_ant, 2, 2)))
        t.putcol("POLARIZATION_TYPE", np.array([["X", "Y"]] * n_ant))
        t.putcol("POL_RESPONSE", np.tile(np.eye(2, dtype=np.complex64), (n_ant, 1, 1)))
        t.putcol("POSITION", np.zeros((n_ant, 3)))
        t.putcol("RECEPTOR_ANGLE", np.tile([0.0, 0.5 * np.pi], (n_ant, 1)))

    freq = np.asarray(vis.freq_hz, dtype=np.float64)
    width = np.full(nchan, float(telescope.channel_width_hz))
    with ct.table(f"{tmp}/SPECTRAL_WINDOW", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("NAME", ["radioshear"])
        t.putcol("NUM_CHAN", np.array([nchan], np.int32))
        t.putcol("CHAN_FREQ", freq[None, :])
        t.putcol("CHAN_WIDTH", width[None, :])
        t.putcol("EFFECTIVE_BW", width[None, :])
        t.putcol("RESOLUTION", width[None, :])
        t.putcol("REF_FREQUENCY", np.array([float(np.mean(freq))]))
        t.putcol("TOTAL_BANDWIDTH", np.array([float(width.sum())]))
        t.putcol("MEAS_FREQ_REF", np.array([5], np.int32))  # TOPO
        t.putcol("NET_SIDEBAND", np.array([1], np.int32))
        t.putcol("IF_CONV_CHAIN", np.array([0], np.int32))
        t.putcol("FREQ_GROUP", np.array([0], np.int32))
        t.putcol("FREQ_GROUP_NAME", [""])
        t.putcol("FLAG_ROW", np.array([False]))

    codes = np.array([[_STOKES[c] for c in CORRELATIONS]], np.int32)
    with ct.table(f"{tmp}/POLARIZATION", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("NUM_CORR", np.array([ncorr], np.int32))
        t.putcol("CORR_TYPE", codes)
        t.putcol("CORR_PRODUCT", np.zeros((1, ncorr, 2), np.int32))
        t.putcol("FLAG_ROW", np.array([False]))

    with ct.table(f"{tmp}/DATA_DESCRIPTION", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("SPECTRAL_WINDOW_ID", np.array([0], np.int32))
        t.putcol("POLARIZATION_ID", np.array([0], np.int32))
        t.putcol("FLAG_ROW", np.array([False]))

    direction = np.array([[[float(obs.ra_rad) % (2.0 * np.pi), float(obs.dec_rad)]]])
    with ct.table(f"{tmp}/FIELD", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("NAME", [f"radioshear-{obs.source_id}"])
        t.putcol("CODE", [""])
        t.putcol("TIME", np.array([t_mid]))
        t.putcol("NUM_POLY", np.array([0], np.int32))
        for col in ("DELAY_DIR", "PHASE_DIR", "REFERENCE_DIR"):
            t.putcol(col, direction)
        t.putcol("SOURCE_ID", np.array([-1], np.int32))
        t.putcol("FLAG_ROW", np.array([False]))

    with ct.table(f"{tmp}/OBSERVATION", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("TELESCOPE_NAME", [TELESCOPE_NAME])
        t.putcol("TIME_RANGE", np.array([[t0, t1]]))
        t.putcol("OBSERVER", ["radioshear"])
        t.putcol("PROJECT", ["radioshear simulation"])
        t.putcol("SCHEDULE_TYPE", [""])
        t.putcol("RELEASE_DATE", np.array([t0]))
        t.putcol("FLAG_ROW", np.array([False]))
        t.putcell("LOG", 0, np.array(["radioshear simulation"]))
        t.putcell("SCHEDULE", 0, np.array([""]))

    with ct.table(f"{tmp}/PROCESSOR", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("TYPE", ["CORRELATOR"])
        t.putcol("SUB_TYPE", ["radioshear"])
        t.putcol("TYPE_ID", np.array([-1], np.int32))
        t.putcol("MODE_ID", np.array([-1], np.int32))
        t.putcol("FLAG_ROW", np.array([False]))

    with ct.table(f"{tmp}/HISTORY", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("TIME", np.array([t_mid]))
        t.putcol("OBSERVATION_ID", np.array([0], np.int32))
        t.putcol("MESSAGE", [f"radioshear simulation of source {obs.source_id}, Stokes I"])
        t.putcol("PRIORITY", ["NORMAL"])
        t.putcol("ORIGIN", ["radioshear.io.ms.write_ms"])
        t.putcol("OBJECT_ID", np.array([0], np.int32))
        t.putcol("APPLICATION", ["radioshear"])
        t.putcell("CLI_COMMAND", 0, np.array([""]))
        t.putcell("APP_PARAMS", 0, np.array([""]))


def _main_tabdesc(nchan: int, ncorr: int) -> dict:
    """MAIN columns that differ from ``default_ms``: fixed shapes, DATA and the spectra."""
    def col(name, value, shape, valuetype, comment):  # options 5 = Direct | FixedShape
        return ct.makearrcoldesc(name, value, shape=shape, valuetype=valuetype, options=5,
                                 comment=comment)

    per_vis, per_corr = [nchan, ncorr], [ncorr]
    return ct.maketabdesc([
        col("DATA", 0j, per_vis, "complex", "The data column"),
        col("FLAG", False, per_vis, "boolean",
            "The data flags, array of bools with same shape as data"),
        col("WEIGHT", 0.0, per_corr, "float", "Weight for each polarization spectrum"),
        col("SIGMA", 0.0, per_corr, "float",
            "Estimated rms noise for channel with unity bandpass response"),
        col("WEIGHT_SPECTRUM", 0.0, per_vis, "float", "Weight for each data point"),
        col("SIGMA_SPECTRUM", 0.0, per_vis, "float", "Estimated rms noise for each data point"),
    ])


def _put_main(ms, obs: Observation, telescope: TelescopeConfig, times: np.ndarray,
              sigma_full: np.ndarray) -> None:
    vis = obs.visibilities
    nrow, nchan = vis.vis.shape
    ncorr = len(CORRELATIONS)
    ms.addrows(nrow)
    interval = np.full(nrow, float(telescope.integration_s))
    zeros = np.zeros(nrow, np.int32)
    ms.putcol("UVW", np.ascontiguousarray(vis.uvw_m, dtype=np.float64))
    ms.putcol("ANTENNA1", np.asarray(vis.ant1, np.int32))
    ms.putcol("ANTENNA2", np.asarray(vis.ant2, np.int32))
    ms.putcol("TIME", times)
    ms.putcol("TIME_CENTROID", times)
    ms.putcol("INTERVAL", interval)
    ms.putcol("EXPOSURE", interval)
    for name in ("ARRAY_ID", "DATA_DESC_ID", "FEED1", "FEED2", "FIELD_ID", "OBSERVATION_ID",
                 "PROCESSOR_ID"):
        ms.putcol(name, zeros)
    ms.putcol("STATE_ID", np.full(nrow, -1, np.int32))
    ms.putcol("SCAN_NUMBER", np.ones(nrow, np.int32))
    ms.putcol("FLAG_ROW", np.zeros(nrow, bool))

    def per_corr(a, dtype):  # repeat along a new last (correlation) axis
        return np.repeat(np.asarray(a)[..., None], ncorr, axis=-1).astype(dtype)

    # radioshear's V is the complex conjugate of the MS's DATA (module docstring)
    ms.putcol("DATA", per_corr(np.conj(vis.vis), np.complex64))
    ms.putcol("FLAG", np.zeros((nrow, nchan, ncorr), bool))
    ms.putcol("SIGMA_SPECTRUM", per_corr(sigma_full, np.float32))
    ms.putcol("WEIGHT_SPECTRUM", per_corr(1.0 / sigma_full**2, np.float32))
    row_weight = np.mean(1.0 / sigma_full**2, axis=1)
    ms.putcol("WEIGHT", per_corr(row_weight, np.float32))
    ms.putcol("SIGMA", per_corr(1.0 / np.sqrt(row_weight), np.float32))


def _check_obs(obs: Observation, telescope: TelescopeConfig, path: Path) -> None:
    vis = obs.visibilities
    if vis is None:
        raise ValueError(f"cannot write {path}: the observation of source {obs.source_id} "
                         "has no visibilities (simulate it with keep_visibilities=True)")
    nrow, nchan = vis.vis.shape
    if vis.uvw_m.shape != (nrow, 3) or vis.time_s.shape != (nrow,):
        raise ValueError(f"cannot write {path}: uvw_m {vis.uvw_m.shape} / time_s "
                         f"{vis.time_s.shape} do not match vis {vis.vis.shape}")
    if nchan != telescope.n_channels or len(vis.freq_hz) != nchan:
        raise ValueError(f"cannot write {path}: the visibilities have {nchan} channel(s), the "
                         f"telescope configuration {telescope.n_channels}")
    if nrow == 0:
        raise ValueError(f"cannot write {path}: no visibilities")
    n_ant = load_layout(telescope.layout).n_dishes
    ants = np.concatenate([np.asarray(vis.ant1), np.asarray(vis.ant2)])
    if ants.min() < 0 or ants.max() >= n_ant:
        raise ValueError(f"cannot write {path}: antenna indices outside the {n_ant} dishes of "
                         f"layout {telescope.layout!r}")


def write_ms(path, obs: Observation, *, telescope: TelescopeConfig,
             overwrite: bool = False) -> Path:
    """Write an observation's visibilities as a Measurement Set v2 (Stokes I).

    The MS is built in a hidden sibling directory and renamed into place at the end, so an
    interrupted or failed write never leaves something at ``path`` that looks complete.

    Parameters
    ----------
    path : str or Path
        The MS directory to create (conventionally ``*.ms``).
    obs : Observation
        With :attr:`~Observation.visibilities`: ``uvw_m`` (nrow, 3) m, ``vis``
        (nrow, nchan) Jy, ``sigma`` (nrow,) or (nrow, nchan) Jy, ``time_s`` (nrow,) s from
        the middle of the track, ``ant1/ant2`` indices into the layout.
    telescope : TelescopeConfig
        The configuration the observation was simulated with: layout (antenna table),
        integration time, channel width and the hour angle of the track.
    overwrite : bool
        Replace an existing ``path``.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    MeasurementSetError
        ``path`` exists and ``overwrite`` is False, ``path`` is a directory that is not a
        casacore table (never replaced), or casacore could not write the MS.
    ValueError
        ``obs`` has no visibilities or they do not match ``telescope``.
    """
    path = Path(path)
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise MeasurementSetError(f"{path}: already exists (pass overwrite=True to replace "
                                  "it)")
    if path.is_dir() and not path.is_symlink() and not (path / "table.dat").is_file():
        raise MeasurementSetError(f"{path}: exists and is not a Measurement Set (no table.dat); "
                                  "refusing to replace it")
    _check_obs(obs, telescope, path)
    if not path.parent.is_dir():
        raise MeasurementSetError(f"{path}: parent directory {path.parent} does not exist")
    vis = obs.visibilities
    nrow, nchan = vis.vis.shape
    ncorr = len(CORRELATIONS)
    sigma_full = _sigma_per_channel(vis.sigma, (nrow, nchan))
    if not np.all(np.isfinite(sigma_full) & (sigma_full > 0)):
        raise ValueError(f"cannot write {path}: sigma must be finite and positive")
    t_mid = track_middle_mjd_s(obs.ra_rad, obs.dec_rad, telescope)
    times = t_mid + np.asarray(vis.time_s, np.float64)

    tag = uuid.uuid4().hex[:8]
    tmp = path.parent / f".{path.name}.tmp-{tag}"
    old = path.parent / f".{path.name}.old-{tag}"
    try:
        try:
            with ct.default_ms(str(tmp), _main_tabdesc(nchan, ncorr)) as ms:
                _put_main(ms, obs, telescope, times, sigma_full)
            _put_subtables(str(tmp), obs, telescope, times, nchan, ncorr)
        except RuntimeError as exc:  # casacore reports its errors as RuntimeError
            raise MeasurementSetError(f"{path}: casacore could not write the Measurement Set "
                                      f"({exc})") from None
        try:
            if path.exists() or path.is_symlink():
                os.replace(path, old)
            try:
                os.replace(tmp, path)
            except OSError:
                if old.exists():  # put the previous MS back
                    os.replace(old, path)
                raise
        except OSError as exc:
            raise MeasurementSetError(f"{path}: cannot move the new Measurement Set into "
                                      f"place ({exc})") from None
    finally:
        for leftover in (tmp, old):
            if leftover.is_dir() and not leftover.is_symlink():
                shutil.rmtree(leftover, ignore_errors=True)
            elif leftover.exists() or leftover.is_symlink():
                leftover.unlink()
    return path


# -- reading ----------------------------------------------------------------------------

def _open(name: str, what: str, path: Path):
    try:
        return ct.table(name, readonly=True, ack=False)
    except RuntimeError as exc:
        raise MeasurementSetError(f"{path}: cannot open {what} ({exc}); expected a readable "
                                  "Measurement Set v2") from None


def _require(t, columns, what: str, path: Path) -> None:
    have = set(t.colnames())
    missing = [c for c in columns if c not in have]
    if missing:
        raise MeasurementSetError(f"{path}: {what} lacks column(s) {', '.join(missing)} "
                                  "(expected a Measurement Set v2)")


def _subtable(path: Path, name: str):
    t = _open(f"{path}::{name}", f"the {name} subtable", path)
    try:
        _require(t, _SUBTABLE_COLUMNS[name], f"the {name} subtable", path)
    except MeasurementSetError:
        t.close()
        raise
    return t


def _column(t, name: str, path: Path, dtype) -> np.ndarray:
    """A whole MAIN column as an ndarray, or a MeasurementSetError saying which one failed."""
    try:
        return np.asarray(t.getcol(name), dtype)
    except RuntimeError as exc:
        raise MeasurementSetError(f"{path}: cannot read column {name} of the MAIN table "
                                  f"({exc}); the Measurement Set is truncated or corrupt"
                                  ) from None


def _cell(t, col: str, row: int, what: str, path: Path):
    if not 0 <= row < t.nrows():
        raise MeasurementSetError(f"{path}: {what} has no row {row} (it has {t.nrows()})")
    return t.getcell(col, row)


def _stokes_i(data, flag, sigma, corr_types, path: Path):
    """Stokes I, its flag and σ from the correlations (last axis)."""
    names = {v: k for k, v in _STOKES.items()}
    present = [names.get(int(c), str(int(c))) for c in corr_types]
    for combo in (("I",), ("XX", "YY"), ("RR", "LL")):
        if all(c in present for c in combo):
            idx = [present.index(c) for c in combo]
            break
    else:
        raise MeasurementSetError(f"{path}: correlations {', '.join(present)} do not give "
                                  "Stokes I (expected I, XX+YY or RR+LL)")
    if len(idx) == 1:
        return data[..., idx[0]], flag[..., idx[0]], sigma[..., idx[0]]
    a, b = idx
    vis = 0.5 * (data[..., a] + data[..., b])
    return vis, flag[..., a] | flag[..., b], 0.5 * np.hypot(sigma[..., a], sigma[..., b])


def read_ms(path, *, imaging: ImagingConfig, data_column: str = "DATA", field_id: int = 0,
            source_id: int = 0) -> Observation:
    """Read a Measurement Set and image it as :func:`~radioshear.observation.observe` does.

    Stokes I is the ``I`` correlation, or ``(XX + YY)/2``, or ``(RR + LL)/2``, conjugated to
    radioshear's sign convention (module docstring).  A visibility flagged in ``FLAG`` or
    ``FLAG_ROW`` (in either of the two correlations), with a non-positive or non-finite
    σ/weight or non-finite data, or on an autocorrelation gets ``vis`` 0, ``sigma`` inf and
    imaging weight 0; rows flagged in every channel are dropped.  σ comes from
    ``SIGMA_SPECTRUM``/``SIGMA`` for ``DATA`` and from ``WEIGHT_SPECTRUM``/``WEIGHT``
    (σ = 1/√w) for other columns, each falling back on the other.  Briggs/natural/uniform
    weights follow ``imaging`` and :func:`radioshear.imaging.imaging_weights`; the dirty
    image and the 2N×2N PSF are made with
    :class:`~radioshear.imaging.gridder.PointingGridder` (ducc0's wgridder when
    ``imaging.wgridding``) and divided by the sum of the weights, as ``observe`` does.

    Parameters
    ----------
    path : str or Path
        The MS directory.
    imaging : ImagingConfig
        Image size, pixel scale, weighting and gridder accuracy.
    data_column : str
        MAIN column of the visibilities, Jy.
    field_id : int
        Rows of this FIELD_ID are read; its ``PHASE_DIR`` is the phase centre.
    source_id : int
        Stored as :attr:`Observation.source_id`.

    Returns
    -------
    Observation
        ``dirty`` (N, N) Jy/beam, ``psf`` (2N, 2N), ``noise_rms`` Jy/beam, ``ra_rad`` in
        [0, 2π), ``dec_rad``, ``visibilities`` (``model`` None, ``time_s`` seconds from the
        middle of the track), ``true_image`` None.

    Raises
    ------
    MeasurementSetError
        ``path`` is missing, is not a casacore table, lacks a needed column or subtable, has
        no rows for ``field_id``, mixes spectral windows, has no Stokes I, or cannot be
        read.
    """
    path = Path(path)
    if not path.exists():
        raise MeasurementSetError(f"{path}: no such Measurement Set (expected an MS "
                                  "directory)")
    if not path.is_dir() or not (path / "table.dat").is_file():
        raise MeasurementSetError(f"{path}: not a Measurement Set (expected a casacore table "
                                  "directory with a table.dat)")
    try:
        return _read(path, imaging, data_column, int(field_id), int(source_id))
    except MeasurementSetError:
        raise
    except (RuntimeError, OSError) as exc:
        raise MeasurementSetError(f"{path}: cannot read the Measurement Set ({exc})") from None


def _read(path: Path, imaging: ImagingConfig, data_column: str, field_id: int,
          source_id: int) -> Observation:
    with contextlib.ExitStack() as stack:
        ms = stack.enter_context(_open(str(path), "the MAIN table", path))
        _require(ms, _MAIN_REQUIRED + (data_column,), "the MAIN table", path)
        cols = set(ms.colnames())
        if not {"SIGMA", "WEIGHT"} & cols:
            raise MeasurementSetError(f"{path}: the MAIN table has neither SIGMA nor WEIGHT "
                                      "(expected a Measurement Set v2)")
        if ms.nrows() == 0:
            raise MeasurementSetError(f"{path}: the MAIN table has no rows (expected "
                                      "visibilities)")
        rows = np.flatnonzero(_column(ms, "FIELD_ID", path, np.int32) == field_id)
        if rows.size == 0:
            raise MeasurementSetError(f"{path}: no rows with FIELD_ID == {field_id}")
        sel = ms if rows.size == ms.nrows() else stack.enter_context(ms.selectrows(rows))
        ddids = np.unique(_column(sel, "DATA_DESC_ID", path, np.int32))
        if len(ddids) != 1:
            raise MeasurementSetError(f"{path}: field {field_id} has rows in data "
                                      f"descriptions {ddids.tolist()}; radioshear reads one "
                                      "spectral window at a time")
        ddid = int(ddids[0])

        dd = stack.enter_context(_subtable(path, "DATA_DESCRIPTION"))
        spw_id = int(_cell(dd, "SPECTRAL_WINDOW_ID", ddid, "DATA_DESCRIPTION", path))
        pol_id = int(_cell(dd, "POLARIZATION_ID", ddid, "DATA_DESCRIPTION", path))
        spw = stack.enter_context(_subtable(path, "SPECTRAL_WINDOW"))
        freq = np.asarray(_cell(spw, "CHAN_FREQ", spw_id, "SPECTRAL_WINDOW", path), np.float64)
        pol = stack.enter_context(_subtable(path, "POLARIZATION"))
        corr = np.atleast_1d(_cell(pol, "CORR_TYPE", pol_id, "POLARIZATION", path))
        field = stack.enter_context(_subtable(path, "FIELD"))
        phase_dir = np.asarray(_cell(field, "PHASE_DIR", field_id, "FIELD", path), np.float64)
        ref = field.getcolkeyword("PHASE_DIR", "MEASINFO").get("Ref", "J2000") \
            if "MEASINFO" in field.getcolkeywords("PHASE_DIR") else "J2000"
        if ref not in ("J2000", "ICRS"):
            raise MeasurementSetError(f"{path}: FIELD PHASE_DIR is in frame {ref!r} "
                                      "(expected J2000 or ICRS)")

        uvw = _column(sel, "UVW", path, np.float64)
        data = np.conj(_column(sel, data_column, path, np.complex128))  # to radioshear's
        flag = _column(sel, "FLAG", path, bool)
        nrow = sel.nrows()
        nchan, ncorr = len(freq), len(corr)
        if data.shape != (nrow, nchan, ncorr) or flag.shape != data.shape:
            raise MeasurementSetError(f"{path}: {data_column} has shape {data.shape[1:]} and "
                                      f"FLAG {flag.shape[1:]} per row (expected "
                                      f"({nchan}, {ncorr}) from the spectral window and "
                                      "polarization)")
        if "FLAG_ROW" in cols:
            flag |= _column(sel, "FLAG_ROW", path, bool)[:, None, None]
        ant1 = _column(sel, "ANTENNA1", path, np.int32)
        ant2 = _column(sel, "ANTENNA2", path, np.int32)
        flag |= (ant1 == ant2)[:, None, None]
        time = _column(sel, "TIME", path, np.float64)
        interval = (_column(sel, "INTERVAL", path, np.float64) if "INTERVAL" in cols
                    else np.zeros(nrow))
        sigma = _read_sigma(sel, set(sel.colnames()), data_column, (nrow, nchan, ncorr), path)

    flag |= ~(np.isfinite(sigma) & (sigma > 0)) | ~np.isfinite(data)
    vis, flag, sigma = _stokes_i(data, flag, sigma, corr, path)
    keep = ~np.all(flag, axis=1)
    if not np.any(keep):
        raise MeasurementSetError(f"{path}: every visibility of field {field_id} is flagged")
    uvw, vis, flag, sigma = uvw[keep], vis[keep], flag[keep], sigma[keep]
    ant1, ant2, time, interval = ant1[keep], ant2[keep], time[keep], interval[keep]
    vis = np.where(flag, 0.0, vis)
    sigma = np.where(flag, np.inf, sigma)
    if np.all(sigma == sigma[:, :1]):
        sigma = np.ascontiguousarray(sigma[:, 0])

    mid = 0.5 * (float(np.min(time - 0.5 * interval)) + float(np.max(time + 0.5 * interval)))
    n, pix, eps = imaging.image_size, imaging.pixel_scale_rad, imaging.epsilon
    shape = vis.shape
    s_full = np.broadcast_to(sigma[:, None] if sigma.ndim == 1 else sigma, shape)
    with np.errstate(divide="ignore", invalid="ignore"):  # σ = inf where flagged
        weights = imaging_weights(uvw, freq, s_full, weighting=imaging.weighting,
                                  robust=imaging.robust, n=n, pixel_scale_rad=pix)
    weights = np.where(flag | ~np.isfinite(weights), 0.0, weights)
    natural = 1.0 / s_full**2
    wsum = weights.sum()
    if imaging.wgridding:
        grid = dict(pixel_scale_rad=pix, epsilon=eps, wgridding=True)
        psf2 = psf_image(uvw, freq, weights, npix=2 * n, **grid)
        dirty = grid_image(vis, uvw, freq, weights, npix=n, **grid) / wsum
    else:
        gr = PointingGridder(uvw, freq, n=n, pixel_scale_rad=pix, epsilon=eps)
        psf_w, _ = gr.psf_pair(weights, natural)
        psf2 = psf_w / wsum
        dirty = gr.image(vis, weights) / wsum
    record = Visibilities(uvw_m=uvw, freq_hz=freq, vis=vis, sigma=sigma, weight=weights,
                          ant1=ant1, ant2=ant2, time_s=time - mid, model=None)
    ra = float(phase_dir.reshape(-1, 2)[0, 0]) % (2.0 * np.pi)
    dec = float(phase_dir.reshape(-1, 2)[0, 1])
    return Observation(source_id=source_id, dirty=dirty, psf=psf2,
                       pixel_scale_arcsec=imaging.pixel_scale_arcsec, ra_rad=ra, dec_rad=dec,
                       noise_rms=noise_rms(weights, np.where(flag, 0.0, s_full)),
                       true_image=None, visibilities=record, catalogue=None)


def _read_sigma(t, cols: set, data_column: str, shape: tuple, path: Path) -> np.ndarray:
    """σ of every visibility and correlation, shape (nrow, nchan, ncorr)."""
    nrow, nchan, ncorr = shape

    def sigma_from(name):
        if name not in cols:
            return None
        try:
            values = np.asarray(t.getcol(name), np.float64)
        except RuntimeError:  # column present but never written (no cells defined)
            return None
        if name.endswith("_SPECTRUM"):
            if values.shape != shape:
                return None
        elif values.shape == (nrow, ncorr):
            values = np.broadcast_to(values[:, None, :], shape)
        else:
            return None
        if name.startswith("WEIGHT"):
            with np.errstate(divide="ignore", invalid="ignore"):
                values = np.where(values > 0, 1.0 / np.sqrt(values), np.inf)
        return values

    order = (("SIGMA_SPECTRUM", "SIGMA", "WEIGHT_SPECTRUM", "WEIGHT") if data_column == "DATA"
             else ("WEIGHT_SPECTRUM", "WEIGHT", "SIGMA_SPECTRUM", "SIGMA"))
    for name in order:
        values = sigma_from(name)
        if values is not None:
            return np.array(values)
    raise MeasurementSetError(f"{path}: neither SIGMA nor WEIGHT has one value per row and "
                              f"correlation ({ncorr}) (expected a Measurement Set v2)")

