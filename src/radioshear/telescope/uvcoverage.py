r"""Earth-rotation synthesis: uvw coordinates of a pointing.

A baseline ``b = r_2 - r_1`` in local ENU at latitude φ is turned into the equatorial
frame (X towards hour angle 0 on the equator, Y towards hour angle -6 h, Z towards the
pole; Thompson, Moran & Swenson 2017, eq. 4.15)

.. math::
    X = -N \sin φ + U \cos φ,\quad Y = E,\quad Z = N \cos φ + U \sin φ,

and projected for hour angle H and declination δ (TMS eq. 4.1):

.. math::
    \begin{pmatrix}u\\v\\w\end{pmatrix} =
    \begin{pmatrix} \sin H & \cos H & 0\\
    -\sin δ\cos H & \sin δ \sin H & \cos δ\\
    \cos δ \cos H & -\cos δ \sin H & \sin δ \end{pmatrix}
    \begin{pmatrix}X\\Y\\Z\end{pmatrix}.

Rows are time-major (all baselines of time 0, then time 1, ...), baselines in
:meth:`Layout.baseline_indices` order, as a Measurement Set orders them.  uvw are in metres
(the MS convention); divide by the wavelength for wavelengths.  The phase centre is taken
as the apparent (of-date) position; precession and aberration are not modelled.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..constants import EARTH_ROTATION_RATE

__all__ = ["UVCoverage", "hour_angles", "compute_uvw", "baseline_xyz", "project_baselines"]


def hour_angles(
    *, start_h: float, duration_h: float, integration_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Times and hour angles of the integration centres.

    Parameters
    ----------
    start_h, duration_h : float
        Hour angle at the start of the track and its duration, hours of UTC time.
    integration_s : float
        Integration time, seconds.

    Returns
    -------
    time_s : ndarray, shape (n_times,), float64
        Seconds from the middle of the track (UTC).
    ha_rad : ndarray, shape (n_times,), float64
        Hour angle of the pointing, radians (advancing at the sidereal rate).
    """
    n_times = int(round(duration_h * 3600.0 / integration_s))
    mid_s = (start_h + 0.5 * duration_h) * 3600.0
    t = (start_h * 3600.0 + (np.arange(n_times) + 0.5) * integration_s) - mid_s
    ha = (t + mid_s) * EARTH_ROTATION_RATE
    return t, ha


def compute_uvw(enu_m: np.ndarray, lat_rad: float, dec_rad: float, ha_rad: np.ndarray,
                ant1: np.ndarray, ant2: np.ndarray) -> np.ndarray:
    """uvw of every (time, baseline), metres.

    Parameters
    ----------
    enu_m : ndarray, shape (n_dishes, 3)
    lat_rad, dec_rad : float
    ha_rad : ndarray, shape (n_times,)
    ant1, ant2 : ndarray, shape (n_baselines,)

    Returns
    -------
    ndarray, shape (n_times * n_baselines, 3), float64
        Baseline vector ``r[ant2] - r[ant1]`` projected; time-major rows.
    """
    return project_baselines(baseline_xyz(enu_m, lat_rad, ant1, ant2), dec_rad, ha_rad)


def baseline_xyz(enu_m: np.ndarray, lat_rad: float, ant1: np.ndarray,
                 ant2: np.ndarray) -> np.ndarray:
    """Equatorial (X, Y, Z) of each baseline ``r[ant2] - r[ant1]``, shape (n_baselines, 3)."""
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    b = enu_m[ant2] - enu_m[ant1]
    e, n, u = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([-n * sl + u * cl, e, n * cl + u * sl], axis=1)


def project_baselines(xyz: np.ndarray, dec_rad: float, ha_rad: np.ndarray) -> np.ndarray:
    """uvw (metres) of equatorial baselines ``xyz`` (n_baselines, 3) at each hour angle.

    Returns
    -------
    ndarray, shape (n_times * n_baselines, 3), time-major.
    """
    sd, cd = np.sin(dec_rad), np.cos(dec_rad)
    sh, ch = np.sin(ha_rad)[:, None], np.cos(ha_rad)[:, None]
    X, Y, Z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    out = np.empty((len(ha_rad), len(X), 3))
    tmp = np.empty((len(ha_rad), len(X)))
    u, v, w = out[..., 0], out[..., 1], out[..., 2]
    np.multiply(sh, X, out=u)
    u += np.multiply(ch, Y, out=tmp)
    # v = sd (-ch X + sh Y) + cd Z ;  w = cd (ch X - sh Y) + sd Z
    np.multiply(ch, X, out=tmp)
    tmp -= sh * Y
    np.multiply(tmp, -sd, out=v)
    v += cd * Z
    np.multiply(tmp, cd, out=w)
    w += sd * Z
    return out.reshape(-1, 3)


@dataclasses.dataclass(frozen=True, eq=False)
class UVCoverage:
    """The uv sampling of one pointing.

    Attributes
    ----------
    uvw_m : ndarray, shape (nrow, 3), float64, metres
    time_s : ndarray, shape (nrow,), float64
        Seconds from the middle of the track.
    ant1, ant2 : ndarray, shape (nrow,), int32
    freq_hz : ndarray, shape (nchan,), float64
        Channel centre frequencies.
    chan_width_hz : float
    integration_s : float
    dec_rad : float
    """

    uvw_m: np.ndarray
    time_s: np.ndarray
    ant1: np.ndarray
    ant2: np.ndarray
    freq_hz: np.ndarray
    chan_width_hz: float
    integration_s: float
    dec_rad: float

    @property
    def nrow(self) -> int:
        return self.uvw_m.shape[0]

    @property
    def n_visibilities(self) -> int:
        """Number of complex visibilities (rows x channels)."""
        return self.nrow * len(self.freq_hz)

    def uvw_lambda(self, chan: int = 0) -> np.ndarray:
        """uvw in wavelengths at channel ``chan``, shape (nrow, 3)."""
        from ..constants import SPEED_OF_LIGHT

        return self.uvw_m * (self.freq_hz[chan] / SPEED_OF_LIGHT)
