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

* **ε** of the reference chapter (Table 1, DeepShape's output) *is* ``g``, in radioshear's
  (x = West, y = North) frame.  Everywhere in radioshear "e", "ε" and "g" mean this
  quantity (see *Names* for which name is used where).
* **RadioLensfit2's e is not g.**  RadioLensfit2 measures angles from ``l`` (East) towards
  ``m`` (North); radioshear from +x (West) towards +y (North).  A direction at angle θ from
  West towards North has ``(x, y) = (cos θ, sin θ)``, so ``(l, m) = (-cos θ, sin θ)``: its
  angle from East towards North is ``θ' = π − θ``, and ``e = |g| exp(2iθ') = |g| exp(−2iθ)
  = conj(g)``.  Hence ``g = (e1, −e2)`` (:func:`g_from_radiolensfit`,
  :func:`g_to_radiolensfit`).  Its matrix ``Ã = [[1−e1, −e2], [−e2, 1+e1]]`` acts on
  ``(l, m)``; it is ``sqrt(1 − |g|²) S⁻¹`` of radioshear's shear matrix (:func:`shear_matrix`,
  acting on (x, y)), not normalised to determinant 1, so RadioLensfit2's scale length is
  ``α_RLF = sqrt(1 − |e|²) α``: radioshear's α is ``α_RLF / sqrt(1 − |e|²)``
  (:func:`scale_from_radiolensfit`).
* **χ**, the distortion ``(a² - b²)/(a² + b²) exp(2 i θ)``, is what unweighted/adaptive
  second moments give (GalSim HSM's ``corrected_e1/e2`` for REGAUSS):
  ``χ = 2 g / (1 + |g|²)``, ``g = χ / (1 + sqrt(1 - |χ|²))``.
* Shear composition is the exact reduced-shear addition of GalSim (``Shear.__add__``).
* The shear matrix ``S(g)`` maps an image to its sheared version, ``I'(x) = I(S⁻¹ x)``
  (:func:`shear_matrix`).
* A rotation of the galaxy by angle φ rotates ``g`` by ``2 φ``: 90° flips its sign
  (:func:`rotate_g`, exactly for multiples of 90°: :func:`rotate90_g`).  A mirror
  (``y → −y`` or ``x → −x``) conjugates it, ``(g1, g2) → (g1, −g2)`` (:func:`mirror_g`);
  the eight symmetries of the square pixel grid act by the signs of :func:`d4_g_signs`.

Names
-----
One name per quantity at each level.  The rule: ``g`` names a *true* ellipticity (a
reduced shear; ``_int`` where a lensing shear is also in play), ``e`` a *measured* estimate
ê of ``g``, ``gamma`` (γ) a shear applied to a field, ``chi`` (χ) a distortion.  All are
dimensionless, components ``1, 2`` in the convention above; arrays of pairs have shape
``(n, 2)``.  Fluxes are ``flux_jy`` (Jy), sizes ``hlr_arcsec`` (half-light radius,
arcsec) or ``scale_arcsec`` (exponential scale length α, arcsec), ``sersic_n``.

======================================  =====================  ==============  ============
level (where)                           true / intrinsic g     shear           measured ê
======================================  =====================  ==============  ============
population record ``Galaxy``            ``g1, g2``             --              --
dataset catalogue, ``obs.catalogue``    ``g1, g2``             --              --
shape methods, ``ShapeResult``          --                     --              ``e1, e2``
metrics (:mod:`radioshear.metrics`)     ``g_true``             --              ``e_est``
bench table (``bench`` results)         ``e1_true, e2_true``   --              ``e1, e2``
simulation rows (shear shards)          ``g1_int, g2_int``     ``gamma1, 2``   ``e1, e2``
shear estimators (``UnitTable``)        ``g_int_mod``          ``gamma``       ``e``
per-field shears (``field_shears``)     --                     ``gamma``       ``ghat``
training set (``trainset.h5``)          ``g``                  --              --
======================================  =====================  ==============  ============

* Shear rows: ``g1_int, g2_int`` is the intrinsic g of that ring member (after its
  rotation), before lensing; the image is lensed by ``sign × gamma``.  ``ghat`` is the
  estimated shear of a field.  SuperCALS' extra columns ``e1_est`` / ``e1_src`` are its
  measured shape before and after the source-level calibration.
* Two on-disk names break the rule and are kept so that existing datasets and result files
  stay readable: the bench table's ``e1_true, e2_true`` (a true g, named ``e``) and the
  shear rows' ``e_int`` (the modulus ``|g_int|``; in memory ``UnitTable.g_int_mod``).

Every conversion goes through the functions below; nothing else in radioshear converts.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import DataError

__all__ = [
    "chi_to_g",
    "g_to_chi",
    "g_from_modulus_angle",
    "rotate_g",
    "rotate90_g",
    "mirror_g",
    "d4_g_signs",
    "shear_matrix",
    "lm_to_radec",
    "g_from_radiolensfit",
    "g_to_radiolensfit",
    "scale_from_radiolensfit",
    "scale_to_radiolensfit",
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


def rotate90_g(g1, g2, k: int):
    r"""Ellipticity of a galaxy rotated by ``k`` × 90°, exactly: ``g → (−1)^k g``.

    :func:`rotate_g` with ``φ = k π/2`` gives ``g e^{i k π}``; in floating point
    ``sin(k π)`` is not 0, so the exact rule is written here.  The sense of the rotation
    does not matter (``(−1)^k = (−1)^{−k}``).

    Parameters
    ----------
    g1, g2 : float or ndarray (numpy or torch)
        Ellipticity components; the dtype is kept.
    k : int
        Number of quarter turns.

    Returns
    -------
    g1, g2 : same type as the input
    """
    if int(k) % 2:
        return -g1, -g2
    return g1, g2


def mirror_g(g1, g2):
    r"""Ellipticity of the mirror image (``y → −y``, array axis −2; or ``x → −x``).

    A mirror in ``y`` maps the position angle θ (from +x towards +y) to −θ, one in ``x``
    maps it to π − θ; either way ``exp(2iθ) → exp(−2iθ)``: ``g → conj(g) = (g1, −g2)``.
    Exact (a negation) and its own inverse.  It also converts a spin-2 vector expressed
    in a frame whose y axis points the other way (e2cnn's image frame, y down) to
    radioshear's.

    Parameters
    ----------
    g1, g2 : float or ndarray (numpy or torch)
        Ellipticity components; the dtype is kept.

    Returns
    -------
    g1, g2 : same type as the input
        ``(g1, −g2)``.
    """
    return g1, -g2


def d4_g_signs(k: int, mirror: bool) -> tuple[float, float]:
    r"""Signs ``(s1, s2)`` by which the eight grid symmetries act on ``g``, exactly.

    The image transform is: mirror ``y → −y`` if ``mirror`` (:func:`mirror_g`), then rotate
    by ``k`` × 90° (:func:`rotate90_g`).  The ellipticity of the transformed image is
    ``(s1 g1, s2 g2)`` with ``s1 = (−1)^k``, ``s2 = (−1)^(k + mirror)``.  The signs are
    ±1, so the same multiplication maps an estimate made on the transformed image back
    (group averaging: ``ĝ = ⅛ Σ s ⊙ ĝ(T x)``).

    Returns
    -------
    s1, s2 : float
        Each exactly ``1.0`` or ``-1.0``.
    """
    k = int(k)
    return (-1.0) ** k, (-1.0) ** (k + bool(mirror))


def shear_matrix(g1: float, g2: float) -> np.ndarray:
    r"""GalSim's shear matrix S of the reduced shear g, in (x = West, y = North).

    .. math::  S = \frac{1}{\sqrt{1 - |g|^2}} \begin{pmatrix} 1 + g_1 & g_2 \\
               g_2 & 1 - g_1 \end{pmatrix},

    symmetric with determinant 1, so shearing preserves flux and area.  A sheared image is
    ``I'(x) = I(S⁻¹ x)``: a circle of radius r becomes the ellipse with semi-axes
    ``r (1 ± |g|)/sqrt(1 − |g|²)`` along θ (axis ratio ``(1 − |g|)/(1 + |g|)``, the
    definition of g); its Fourier transform is ``F(Sᵀ k) = F(S k)``.  A covariance
    ``C`` becomes ``S C Sᵀ``.  Equals ``galsim.Shear(g1=, g2=).getMatrix()`` (to
    rounding: GalSim computes ``1 − |g|²`` from ``abs(g)``).

    Parameters
    ----------
    g1, g2 : float
        Reduced shear, ``|g| < 1``.

    Returns
    -------
    ndarray, shape (2, 2), float64

    Raises
    ------
    DataError
        ``|g| >= 1`` (or not finite): no such shear.
    """
    det = 1 - g1 * g1 - g2 * g2
    if not det > 0:
        raise DataError(f"shear_matrix: |g| = {math.hypot(g1, g2)} is not below 1")
    return np.array([[1 + g1, g2], [g2, 1 - g1]]) / math.sqrt(det)


def g_from_radiolensfit(e1, e2):
    r"""radioshear's g of RadioLensfit2's ellipticity ``e``: ``g = (e1, −e2)``.

    RadioLensfit2 measures angles from ``l`` (East) towards ``m`` (North), radioshear from
    +x (West) towards +y (North); the angle θ' of the one is π − θ of the other, so
    ``e = |g| e^{2iθ'} = conj(g)`` (module docstring).  Its own inverse.

    Parameters
    ----------
    e1, e2 : float or ndarray
        RadioLensfit2's ellipticity components (a reduced shear in its frame).

    Returns
    -------
    g1, g2 : float or ndarray, float64
    """
    return np.asarray(e1, dtype=float), -np.asarray(e2, dtype=float)


def g_to_radiolensfit(g1, g2):
    """RadioLensfit2's ``e`` of radioshear's g: ``e = (g1, −g2)`` (:func:`g_from_radiolensfit`)."""
    return np.asarray(g1, dtype=float), -np.asarray(g2, dtype=float)


def scale_from_radiolensfit(alpha, e1, e2):
    r"""radioshear's exponential scale length of RadioLensfit2's ``α``: ``α / sqrt(1 − |e|²)``.

    RadioLensfit2's model is ``I(|Ã x| / α)`` with ``Ã`` not normalised to determinant 1;
    ``Ã = sqrt(1 − |g|²) S⁻¹`` (module docstring), so the same profile is
    ``I(|S⁻¹ x| / (α / sqrt(1 − |e|²)))`` in radioshear's (GalSim's) form.

    Parameters
    ----------
    alpha : float or ndarray
        RadioLensfit2's scale length (any angular unit; the result has the same).
    e1, e2 : float or ndarray
        RadioLensfit2's ellipticity, ``|e| < 1``.
    """
    e1, e2 = np.asarray(e1, dtype=float), np.asarray(e2, dtype=float)
    return np.asarray(alpha, dtype=float) / np.sqrt(1.0 - (e1 * e1 + e2 * e2))


def scale_to_radiolensfit(scale, g1, g2):
    """RadioLensfit2's ``α`` of radioshear's scale length: ``α sqrt(1 − |g|²)``
    (:func:`scale_from_radiolensfit`)."""
    g1, g2 = np.asarray(g1, dtype=float), np.asarray(g2, dtype=float)
    return np.asarray(scale, dtype=float) * np.sqrt(1.0 - (g1 * g1 + g2 * g2))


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


def lm_to_radec(l_, m_, ra0_rad: float, dec0_rad: float):
    """``(ra, dec)`` (radians) of direction cosines ``l`` (East), ``m`` (North) about the
    phase centre ``(ra0, dec0)``: the inverse of the SIN projection
    (:func:`radioshear.methods.lensfit.radec_to_lm`).

    Returns
    -------
    ra, dec : ndarray, float64 (``ra`` in ``[0, 2π)``)
    """
    l_, m_ = np.asarray(l_, dtype=float), np.asarray(m_, dtype=float)
    n_ = np.sqrt(np.maximum(1.0 - l_ * l_ - m_ * m_, 0.0))
    dec = np.arcsin(m_ * math.cos(dec0_rad) + n_ * math.sin(dec0_rad))
    ra = ra0_rad + np.arctan2(l_, n_ * math.cos(dec0_rad) - m_ * math.sin(dec0_rad))
    return np.mod(ra, 2.0 * math.pi), dec
