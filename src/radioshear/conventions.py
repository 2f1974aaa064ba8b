r"""The one place where radioshear's conventions are written down.

Sky axes and image arrays
-------------------------
* Images are ``numpy`` arrays of shape ``(ny, nx)`` indexed ``[iy, ix]`` (GalSim's
  ``Image.array`` order).  **+x points West (RA decreasing), +y points North.**  An array
  therefore maps onto a FITS image directly: FITS axis 1 is x with ``CDELT1 < 0`` (RA
  increases to the left, as WSClean and CASA write it), axis 2 is y with ``CDELT2 > 0``.
* The phase centre is pixel ``[N // 2, N // 2]`` (0-based), i.e. FITS ``CRPIX = N/2 + 1``;
  for even N this is GalSim's ``Image.center`` and ducc0's image centre.
* Direction cosines: ``l`` east, ``m`` north, so ``x * pixel = -l`` and ``y * pixel = m``.

Visibilities
------------
* ``V(u, v, w) = sum_pix I(l, m) exp(-2 pi i (u l + v m + w (n - 1)))`` with
  ``uvw = r[ant2] - r[ant1]`` projected (:mod:`radioshear.telescope.uvcoverage`), ``u``
  towards East, ``v`` North, in wavelengths (ducc0's sign).  casacore computes the same
  uvw for a Measurement Set, but the MS ``DATA`` column holds the complex conjugate
  (WSClean images unconjugated data reflected through the phase centre);
  :mod:`radioshear.io.ms` conjugates on writing and reading, checked against WSClean.
* Array ``uvw`` has shape ``(nrow, 3)``, float64, metres; divide by the wavelength for λ.
* ducc0 wants its image as ``[i_l, i_m]`` with l increasing along axis 0; radioshear images
  are handed to it as ``image.T`` with ``flip_u=True`` (x = -l), see :func:`to_ducc`.

Ellipticity
-----------
radioshear's ellipticity is the **reduced shear** ``g = (a - b)/(a + b) exp(2 i θ)``, exactly
GalSim's ``Shear(g1=, g2=)``, where ``a, b`` are the semi-axes and θ is the position angle
of the major axis measured from +x (West) towards +y (North).  In the sky's usual position
angle (east of North) ``PA = θ - 90°``, so ``g = -|g| exp(2 i PA)``.  ``g1 > 0``: elongated
East-West; ``g2 > 0``: elongated along North-West/South-East.

* **ε** of the reference chapter (Table 1, RadioLensfit's matrix, DeepShape's output) *is*
  ``g``: RadioLensfit's ``Ã = [[1-ε1, -ε2], [-ε2, 1+ε1]]`` is the inverse shear matrix with
  ``g = ε`` up to a scalar factor.  Everywhere in radioshear "e", "ε" and "g" mean this.
* **χ**, the distortion ``(a² - b²)/(a² + b²) exp(2 i θ)``, is what unweighted/adaptive
  second moments give (GalSim HSM's ``corrected_e1/e2`` for REGAUSS):
  ``χ = 2 g / (1 + |g|²)``, ``g = χ / (1 + sqrt(1 - |χ|²))``.
* Shear composition is the exact reduced-shear addition of GalSim (``Shear.__add__``).
* A rotation of the galaxy by angle φ rotates ``g`` by ``2 φ``: 90° flips its sign.

Every conversion goes through the functions below; nothing else in radioshear converts.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "chi_to_g",
    "g_to_chi",
    "g_from_modulus_angle",
    "rotate_g",
    "to_ducc",
    "from_ducc",
]


def chi_to_g(chi1, chi2):
    """Convert a distortion χ to a reduced shear g (both as components).

    Parameters
    ----------
    chi1, chi2 : float or ndarray
        Distortion components, ``|χ| < 1``.

    Returns
    -------
    g1, g2 : float or ndarray
        ``g = χ / (1 + sqrt(1 - |χ|²))``.
    """
    chi1 = np.asarray(chi1, dtype=float)
    chi2 = np.asarray(chi2, dtype=float)
    mod2 = chi1 * chi1 + chi2 * chi2
    fac = 1.0 / (1.0 + np.sqrt(np.clip(1.0 - mod2, 0.0, None)))
    return chi1 * fac, chi2 * fac


def g_to_chi(g1, g2):
    """Convert a reduced shear g to a distortion χ = 2g / (1 + |g|²)."""
    g1 = np.asarray(g1, dtype=float)
    g2 = np.asarray(g2, dtype=float)
    fac = 2.0 / (1.0 + g1 * g1 + g2 * g2)
    return g1 * fac, g2 * fac


def g_from_modulus_angle(modulus, theta_rad):
    """Components of ``|g| exp(2 i θ)``; θ from +x (West) towards +y (North), radians."""
    modulus = np.asarray(modulus, dtype=float)
    return modulus * np.cos(2.0 * theta_rad), modulus * np.sin(2.0 * theta_rad)


def rotate_g(g1, g2, phi_rad):
    """Ellipticity of a galaxy rotated by φ (counter-clockwise, x towards y): g → g e^{2iφ}."""
    c, s = np.cos(2.0 * phi_rad), np.sin(2.0 * phi_rad)
    g1 = np.asarray(g1, dtype=float)
    g2 = np.asarray(g2, dtype=float)
    return c * g1 - s * g2, s * g1 + c * g2


def to_ducc(image):
    """Return a radioshear image ``[iy, ix]`` in ducc0's ``[i_l, i_m]`` layout.

    Use with ``flip_u=True`` in every ducc0 wgridder call: ducc0's first axis then runs
    along -l = +x.  The result is a C-contiguous copy.
    """
    return np.ascontiguousarray(np.asarray(image).T)


def from_ducc(image):
    """Inverse of :func:`to_ducc`."""
    return np.ascontiguousarray(np.asarray(image).T)


def chi_modulus_from_g(g_modulus):
    """Modulus of the distortion of a reduced shear of modulus ``|g|``.

    Parameters
    ----------
    g_modulus : float or ndarray
        ``|g|``, in ``[0, 1)``.

    Returns
    -------
    float or ndarray
        ``|χ| = 2 |g| / (1 + |g|²)`` (:func:`g_to_chi` for a modulus).
    """
    g = np.asarray(g_modulus, dtype=float)
    return 2.0 * g / (1.0 + g * g)


def g_modulus_from_chi(chi_modulus):
    """Modulus of the reduced shear of a distortion of modulus ``|χ|`` (inverse of
    :func:`chi_modulus_from_g`).

    Parameters
    ----------
    chi_modulus : float or ndarray
        ``|χ|``, in ``[0, 1]``.

    Returns
    -------
    float or ndarray
        ``|g| = |χ| / (1 + sqrt(1 - |χ|²))`` (:func:`chi_to_g` for a modulus).
    """
    chi = np.asarray(chi_modulus, dtype=float)
    return chi / (1.0 + np.sqrt(1.0 - chi * chi))


def chi_g_area_jacobian(g_modulus):
    """Area Jacobian ``d²χ / d²g`` of the map g → χ at modulus ``|g|``.

    An isotropic density in the χ plane, ``p_χ``, is ``p_χ(χ(g)) d²χ/d²g`` per unit area
    of the g plane, with ``d²χ/d²g = (|χ| / |g|) d|χ|/d|g|``.

    Parameters
    ----------
    g_modulus : float or ndarray
        ``|g|``, in ``[0, 1)``.

    Returns
    -------
    float or ndarray
        ``4 (1 - |g|²) / (1 + |g|²)³``.
    """
    g = np.asarray(g_modulus, dtype=float)
    return 4.0 * (1.0 - g * g) / (1.0 + g * g) ** 3


__all__ += ["chi_modulus_from_g", "g_modulus_from_chi", "chi_g_area_jacobian"]
