"""Tests of radioshear.conventions: ellipticity algebra, array axes, the visibility phase.

Tiers: analytic identities, properties on random inputs (fixed seeds), cross-checks against
GalSim (shapes, moments) and against a brute-force numpy DFT (visibility phase).
"""

import galsim
import numpy as np
import pytest

from radioshear.constants import ARCSEC_TO_RAD, SPEED_OF_LIGHT
from radioshear.conventions import (
    chi_to_g,
    d4_g_signs,
    from_ducc,
    g_from_modulus_angle,
    g_from_radiolensfit,
    g_to_chi,
    g_to_radiolensfit,
    mirror_g,
    rotate90_g,
    rotate_g,
    scale_from_radiolensfit,
    scale_to_radiolensfit,
    shear_matrix,
    to_ducc,
)
from radioshear.errors import DataError
from radioshear.observation import predict_image

PIX_RAD = 0.143 * ARCSEC_TO_RAD
FREQ_HZ = 1.4e9


def _random_g(seed, n, gmax=0.95):
    rng = np.random.default_rng(seed)
    mod = gmax * np.sqrt(rng.random(n))
    ang = rng.uniform(0.0, np.pi, n)
    return mod * np.cos(2 * ang), mod * np.sin(2 * ang)


def _moments(arr):
    """Flux-weighted centroid and second moments, x = axis 1 (columns), y = axis 0 (rows)."""
    ny, nx = arr.shape
    y, x = np.mgrid[0:ny, 0:nx].astype(float)
    f = arr.sum()
    xc, yc = (arr * x).sum() / f, (arr * y).sum() / f
    ixx = (arr * (x - xc) ** 2).sum() / f
    iyy = (arr * (y - yc) ** 2).sum() / f
    ixy = (arr * (x - xc) * (y - yc)).sum() / f
    return xc, yc, ixx, iyy, ixy


def _draw(prof, n=96, scale=0.1):
    img = galsim.ImageD(n, n, scale=scale)
    prof.drawImage(image=img, method="no_pixel")
    return img.array.copy()


# --------------------------------------------------------------------------- analytic


class TestChiG:
    def test_zero_is_fixed_point(self):
        assert chi_to_g(0.0, 0.0) == (0.0, 0.0)
        assert g_to_chi(0.0, 0.0) == (0.0, 0.0)

    @pytest.mark.parametrize("g", [0.1, 0.3, 0.5, 0.9])
    def test_known_values(self, g):
        # chi = 2g/(1+g^2) along g1, and along g2
        chi = 2 * g / (1 + g * g)
        c1, c2 = g_to_chi(g, 0.0)
        assert c1 == pytest.approx(chi, rel=1e-14) and c2 == 0.0
        c1, c2 = g_to_chi(0.0, g)
        assert c2 == pytest.approx(chi, rel=1e-14) and c1 == 0.0
        g1, g2 = chi_to_g(chi, 0.0)
        assert g1 == pytest.approx(g, rel=1e-12) and g2 == 0.0

    def test_chi_of_unit_is_unit(self):
        # |g| -> 1 maps to |chi| -> 1: the line segment limit
        c1, c2 = g_to_chi(np.cos(0.3), np.sin(0.3))
        assert np.hypot(c1, c2) == pytest.approx(1.0, abs=1e-14)

    def test_round_trip_g_chi_g(self):
        g1, g2 = _random_g(101, 2000)
        h1, h2 = chi_to_g(*g_to_chi(g1, g2))
        np.testing.assert_allclose(h1, g1, rtol=0, atol=1e-12)
        np.testing.assert_allclose(h2, g2, rtol=0, atol=1e-12)

    def test_round_trip_chi_g_chi(self):
        c1, c2 = _random_g(102, 2000, gmax=0.999)
        d1, d2 = g_to_chi(*chi_to_g(c1, c2))
        np.testing.assert_allclose(d1, c1, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d2, c2, rtol=0, atol=1e-12)

    def test_modulus_monotone_and_angle_preserved(self):
        g1, g2 = _random_g(103, 500)
        c1, c2 = g_to_chi(g1, g2)
        assert np.all(np.hypot(c1, c2) >= np.hypot(g1, g2) - 1e-15)
        # same orientation: chi is a positive multiple of g
        np.testing.assert_allclose(np.arctan2(c2, c1), np.arctan2(g2, g1), atol=1e-12)

    def test_arrays_keep_shape(self):
        g1 = np.zeros((3, 4)) + 0.2
        c1, c2 = g_to_chi(g1, -g1)
        assert c1.shape == (3, 4) and c2.shape == (3, 4)


class TestGalSimAgreement:
    def test_g_to_chi_matches_galsim_e(self):
        g1, g2 = _random_g(104, 200)
        for a, b in zip(g1, g2, strict=True):
            s = galsim.Shear(g1=a, g2=b)
            c1, c2 = g_to_chi(a, b)
            assert c1 == pytest.approx(s.e1, abs=1e-12)
            assert c2 == pytest.approx(s.e2, abs=1e-12)

    def test_chi_to_g_matches_galsim_g(self):
        c1, c2 = _random_g(105, 200, gmax=0.99)
        for a, b in zip(c1, c2, strict=True):
            s = galsim.Shear(e1=a, e2=b)
            h1, h2 = chi_to_g(a, b)
            assert h1 == pytest.approx(s.g1, abs=1e-12)
            assert h2 == pytest.approx(s.g2, abs=1e-12)


class TestRotation:
    @pytest.mark.parametrize("g1,g2", [(0.3, 0.0), (0.0, 0.2), (0.15, -0.4)])
    def test_90_degrees_flips_sign(self, g1, g2):
        r1, r2 = rotate_g(g1, g2, np.pi / 2)
        assert r1 == pytest.approx(-g1, abs=1e-15)
        assert r2 == pytest.approx(-g2, abs=1e-15)

    def test_45_degrees_maps_g1_to_g2(self):
        r1, r2 = rotate_g(0.3, 0.0, np.pi / 4)
        assert r1 == pytest.approx(0.0, abs=1e-15)
        assert r2 == pytest.approx(0.3, abs=1e-15)
        # and g2 to -g1
        r1, r2 = rotate_g(0.0, 0.3, np.pi / 4)
        assert r1 == pytest.approx(-0.3, abs=1e-15) and r2 == pytest.approx(0.0, abs=1e-15)

    def test_180_degrees_identity_and_modulus_preserved(self):
        g1, g2 = _random_g(106, 300)
        r1, r2 = rotate_g(g1, g2, np.pi)
        np.testing.assert_allclose(r1, g1, atol=1e-14)
        np.testing.assert_allclose(r2, g2, atol=1e-14)
        phi = np.random.default_rng(107).uniform(-np.pi, np.pi, 300)
        r1, r2 = rotate_g(g1, g2, phi)
        np.testing.assert_allclose(np.hypot(r1, r2), np.hypot(g1, g2), atol=1e-14)

    def test_composition(self):
        g1, g2 = _random_g(108, 50)
        a, b = 0.37, -1.1
        np.testing.assert_allclose(rotate_g(*rotate_g(g1, g2, a), b),
                                   rotate_g(g1, g2, a + b), atol=1e-14)

    @pytest.mark.parametrize("phi_deg", [30.0, 90.0, -63.0])
    def test_matches_galsim_rotation_of_image(self, phi_deg):
        """A GalSim profile sheared by g then rotated by φ (counter-clockwise, x towards y)
        is the same image as the profile sheared by rotate_g(g, φ)."""
        g1, g2 = 0.25, 0.1
        base = galsim.Gaussian(sigma=0.8)
        rot = base.shear(g1=g1, g2=g2).rotate(phi_deg * galsim.degrees)
        r1, r2 = rotate_g(g1, g2, np.deg2rad(phi_deg))
        direct = base.shear(g1=float(r1), g2=float(r2))
        a, b = _draw(rot), _draw(direct)
        assert np.max(np.abs(a - b)) < 1e-9 * np.max(a)


class TestModulusAngle:
    def test_components(self):
        g1, g2 = g_from_modulus_angle(0.4, 0.0)
        assert (g1, g2) == pytest.approx((0.4, 0.0), abs=1e-15)
        g1, g2 = g_from_modulus_angle(0.4, np.pi / 4)  # major axis along x=y
        assert (g1, g2) == pytest.approx((0.0, 0.4), abs=1e-15)
        g1, g2 = g_from_modulus_angle(0.4, np.pi / 2)  # major axis along y (North)
        assert (g1, g2) == pytest.approx((-0.4, 0.0), abs=1e-15)

    def test_modulus_and_half_angle(self):
        rng = np.random.default_rng(109)
        mod = rng.random(400) * 0.9
        th = rng.uniform(0, np.pi, 400)
        g1, g2 = g_from_modulus_angle(mod, th)
        np.testing.assert_allclose(np.hypot(g1, g2), mod, atol=1e-14)
        back = np.mod(0.5 * np.arctan2(g2, g1), np.pi)
        ok = mod > 1e-6
        d = np.angle(np.exp(2j * (back[ok] - th[ok])))
        np.testing.assert_allclose(d, 0.0, atol=1e-10)

    def test_sky_position_angle_relation(self):
        # PA east of North = theta - 90 deg, so g = -|g| exp(2 i PA)
        pa = np.deg2rad(20.0)
        g1, g2 = g_from_modulus_angle(0.3, pa + np.pi / 2)
        want = -0.3 * np.exp(2j * pa)
        assert g1 == pytest.approx(want.real, abs=1e-15)
        assert g2 == pytest.approx(want.imag, abs=1e-15)

    def test_major_axis_of_galsim_image_at_theta(self):
        """Second moments of a GalSim image of g_from_modulus_angle(|g|, θ) have their major
        axis at θ from +x (columns) towards +y (rows)."""
        for theta_deg in (0.0, 25.0, 60.0, 110.0):
            g1, g2 = g_from_modulus_angle(0.3, np.deg2rad(theta_deg))
            arr = _draw(galsim.Gaussian(sigma=0.8).shear(g1=float(g1), g2=float(g2)))
            _, _, ixx, iyy, ixy = _moments(arr)
            pa = np.rad2deg(0.5 * np.arctan2(2 * ixy, ixx - iyy))
            assert np.angle(np.exp(2j * np.deg2rad(pa - theta_deg))) == pytest.approx(0, abs=1e-3)


# --------------------------------------------------------------------------- array axes


class TestGalSimImageAxes:
    def test_g1_positive_elongated_along_axis1(self):
        arr = _draw(galsim.Gaussian(sigma=0.8).shear(g1=0.3, g2=0.0))
        _, _, ixx, iyy, ixy = _moments(arr)
        assert ixx > 1.5 * iyy  # (1.3/0.7)^2 = 3.4 for an untruncated Gaussian
        assert abs(ixy) < 1e-6 * ixx
        # moments give chi: (ixx - iyy)/(ixx + iyy) = chi1 = 2g/(1+g^2)
        assert (ixx - iyy) / (ixx + iyy) == pytest.approx(2 * 0.3 / 1.09, abs=1e-4)

    def test_g1_negative_elongated_along_axis0(self):
        arr = _draw(galsim.Gaussian(sigma=0.8).shear(g1=-0.3, g2=0.0))
        _, _, ixx, iyy, _ = _moments(arr)
        assert iyy > 1.5 * ixx

    def test_g2_positive_elongated_along_diagonal(self):
        arr = _draw(galsim.Gaussian(sigma=0.8).shear(g1=0.0, g2=0.3))
        _, _, ixx, iyy, ixy = _moments(arr)
        assert ixy > 0.3 * ixx
        assert ixx == pytest.approx(iyy, rel=1e-6)
        assert 2 * ixy / (ixx + iyy) == pytest.approx(2 * 0.3 / 1.09, abs=1e-4)
        # direct look: the profile along the x=y diagonal is wider than along x=-y
        n = arr.shape[0]
        c = n // 2
        k = 8
        assert arr[c + k, c + k] > 3 * arr[c + k, c - k]

    def test_positive_x_offset_moves_along_columns(self):
        img = galsim.ImageD(64, 64, scale=0.1)
        # img.center is 0-based pixel [32, 32]; +5 in GalSim x is +5 columns
        pos = galsim.PositionD(img.center.x + 5.0, img.center.y)
        galsim.Gaussian(sigma=0.3).drawImage(image=img, method="no_pixel", center=pos)
        xc, yc, *_ = _moments(img.array)
        assert xc == pytest.approx(32 + 5, abs=1e-6)
        assert yc == pytest.approx(32, abs=1e-6)


class TestDuccLayout:
    def test_transpose_and_inverse(self):
        a = np.random.default_rng(110).random((6, 10))
        d = to_ducc(a)
        assert d.shape == (10, 6)
        np.testing.assert_array_equal(d, a.T)
        assert d.flags.c_contiguous
        back = from_ducc(d)
        np.testing.assert_array_equal(back, a)
        assert back.flags.c_contiguous
        np.testing.assert_array_equal(to_ducc(from_ducc(a)), a)

    def test_is_copy(self):
        a = np.zeros((4, 4))
        d = to_ducc(a)
        d[0, 1] = 1.0
        assert a[1, 0] == 0.0


# --------------------------------------------------------------------------- visibility phase


def _uvw_rows(seed, nrow=50, extent_m=50e3, w_extent_m=0.0):
    rng = np.random.default_rng(seed)
    uvw = rng.uniform(-extent_m, extent_m, (nrow, 3))
    uvw[:, 2] *= w_extent_m / extent_m
    return uvw


def _dft(image, uvw_m, pix, freq, wterm=False):
    ny, nx = image.shape
    iy, ix = np.nonzero(image)
    dx, dy = ix - nx // 2, iy - ny // 2
    l, m = -dx * pix, dy * pix
    n = np.sqrt(1 - l * l - m * m)
    u, v, w = (uvw_m * (freq / SPEED_OF_LIGHT)).T
    ph = np.outer(u, l) + np.outer(v, m)
    if wterm:
        ph = ph + np.outer(w, n - 1)
    return np.exp(-2j * np.pi * ph) @ image[iy, ix]


class TestVisibilityPhase:
    @pytest.mark.parametrize("dx,dy", [(5, 0), (0, 5), (-7, 3), (11, -9)])
    def test_point_source_phase(self, dx, dy):
        """(+dx columns, +dy rows) from the centre: l = -dx pix (x is West), m = +dy pix."""
        n = 64
        img = np.zeros((n, n))
        img[n // 2 + dy, n // 2 + dx] = 1.0
        uvw = _uvw_rows(200 + 10 * dx + dy)
        vis = predict_image(img, uvw, np.array([FREQ_HZ]), pixel_scale_rad=PIX_RAD,
                            epsilon=1e-10)[:, 0]
        u, v = uvw[:, 0] * FREQ_HZ / SPEED_OF_LIGHT, uvw[:, 1] * FREQ_HZ / SPEED_OF_LIGHT
        want = np.exp(-2j * np.pi * (u * (-dx * PIX_RAD) + v * (dy * PIX_RAD)))
        np.testing.assert_allclose(vis, want, rtol=0, atol=1e-8)
        # the phases are not trivial: the opposite convention would be far off
        assert np.max(np.abs(vis - np.conj(want))) > 0.5

    def test_centre_pixel_is_real(self):
        n = 64
        img = np.zeros((n, n))
        img[n // 2, n // 2] = 2.5
        vis = predict_image(img, _uvw_rows(211), np.array([FREQ_HZ]), pixel_scale_rad=PIX_RAD,
                            epsilon=1e-10)
        np.testing.assert_allclose(vis, 2.5, atol=1e-8)

    def test_random_image_against_dft_two_channels(self):
        n = 32
        img = np.random.default_rng(212).random((n, n))
        uvw = _uvw_rows(213)
        freqs = np.array([1.2e9, 1.6e9])
        vis = predict_image(img, uvw, freqs, pixel_scale_rad=PIX_RAD, epsilon=1e-10)
        assert vis.shape == (50, 2)
        for c, f in enumerate(freqs):
            ref = _dft(img, uvw, PIX_RAD, f)
            np.testing.assert_allclose(vis[:, c], ref, rtol=0, atol=1e-7 * np.abs(ref).max())

    def test_w_ignored_without_wgridding(self):
        n = 32
        img = np.random.default_rng(214).random((n, n))
        uvw = _uvw_rows(215)
        uvw0 = uvw.copy()
        uvw0[:, 2] = 0.0
        kw = dict(pixel_scale_rad=PIX_RAD, epsilon=1e-10)
        a = predict_image(img, uvw, np.array([FREQ_HZ]), **kw)
        b = predict_image(img, uvw0, np.array([FREQ_HZ]), **kw)
        np.testing.assert_allclose(a, b, atol=1e-9)

    def test_galsim_sheared_source_phase_symmetry(self):
        """A real, point-symmetric image has real visibilities; shifting it by +dx columns
        multiplies them by exp(-2πi u (-dx pix))."""
        n = 64
        prof = galsim.Gaussian(sigma=0.4).shear(g1=0.2, g2=0.1)
        img0 = galsim.ImageD(n, n, scale=0.143)
        prof.drawImage(image=img0, method="no_pixel", center=img0.center)
        a0 = img0.array.copy()
        # point symmetric about pixel [n//2, n//2]
        np.testing.assert_allclose(a0[1:, 1:], a0[1:, 1:][::-1, ::-1], atol=1e-14)
        uvw = _uvw_rows(216, extent_m=20e3)
        f = np.array([FREQ_HZ])
        kw = dict(pixel_scale_rad=PIX_RAD, epsilon=1e-10)
        v0 = predict_image(a0, uvw, f, **kw)[:, 0]
        assert np.max(np.abs(v0.imag)) < 1e-8 * np.max(np.abs(v0))
        v1 = predict_image(np.roll(a0, 4, axis=1), uvw, f, **kw)[:, 0]
        u = uvw[:, 0] * FREQ_HZ / SPEED_OF_LIGHT
        np.testing.assert_allclose(v1, v0 * np.exp(-2j * np.pi * u * (-4 * PIX_RAD)),
                                   atol=1e-8 * np.max(np.abs(v0)))

    def test_w_term_sign_with_wgridding(self):
        """With a large field (10″ pixels, 25 px offset) the w phase 2π w (n-1) is ~7 rad, so
        the sign of the w-term is visible."""
        n = 64
        pix = 10.0 * ARCSEC_TO_RAD
        img = np.zeros((n, n))
        img[n // 2 - 20, n // 2 + 25] = 1.0
        rng = np.random.default_rng(217)
        lam = SPEED_OF_LIGHT / FREQ_HZ
        uv = rng.uniform(-1, 1, (50, 2)) * 0.4 / (2 * pix) * lam  # inside the image Nyquist
        uvw = np.column_stack([uv, rng.uniform(-1, 1, 50) * 2e5 * lam])
        vis = predict_image(img, uvw, np.array([FREQ_HZ]), pixel_scale_rad=pix,
                            epsilon=1e-10, wgridding=True)[:, 0]
        ref = _dft(img, uvw, pix, FREQ_HZ, wterm=True)
        np.testing.assert_allclose(vis, ref, rtol=0, atol=1e-4)


# --------------------------------------------------------------------------- shear matrix


def _measured_g(arr):
    """g of an image from its unweighted second moments (x = columns, y = rows)."""
    _, _, ixx, iyy, ixy = _moments(arr)
    tr = ixx + iyy
    return chi_to_g((ixx - iyy) / tr, 2 * ixy / tr)


class TestShearMatrix:
    def test_matches_galsim_get_matrix(self):
        g1, g2 = _random_g(201, 300)
        for a, b in zip(g1, g2, strict=True):
            want = galsim.Shear(g1=float(a), g2=float(b)).getMatrix()
            np.testing.assert_allclose(shear_matrix(float(a), float(b)), want, rtol=0,
                                       atol=1e-13 * np.max(np.abs(want)))

    def test_symmetric_unit_determinant_and_axes(self):
        for g1, g2 in [(0.0, 0.0), (0.3, 0.0), (0.1, -0.4), (-0.55, 0.55)]:
            s = shear_matrix(g1, g2)
            g = np.hypot(g1, g2)
            assert np.array_equal(s, s.T)
            assert np.linalg.det(s) == pytest.approx(1.0, abs=1e-14)
            # semi-axes (1 ± |g|)/sqrt(1 - |g|²): axis ratio (1 - |g|)/(1 + |g|)
            lo, hi = np.linalg.eigvalsh(s)
            assert hi == pytest.approx((1 + g) / np.sqrt(1 - g * g), rel=1e-14)
            assert lo == pytest.approx((1 - g) / np.sqrt(1 - g * g), rel=1e-14)
        assert np.array_equal(shear_matrix(0.0, 0.0), np.eye(2))

    def test_covariance_of_sheared_galsim_gaussian(self):
        """A round Gaussian of covariance σ² 1 sheared by g has covariance S σ² Sᵀ."""
        sigma, scale = 0.8, 0.1
        for g1, g2 in [(0.3, 0.0), (0.1, -0.35), (-0.2, 0.25)]:
            arr = _draw(galsim.Gaussian(sigma=sigma).shear(g1=g1, g2=g2), n=128, scale=scale)
            _, _, ixx, iyy, ixy = _moments(arr)
            s = shear_matrix(g1, g2)
            want = s @ (np.eye(2) * (sigma / scale) ** 2) @ s.T
            np.testing.assert_allclose([[ixx, ixy], [ixy, iyy]], want, rtol=1e-6, atol=1e-6)

    @pytest.mark.parametrize("g", [(1.0, 0.0), (0.8, 0.7), (np.nan, 0.0)])
    def test_no_shear_beyond_unit_modulus(self, g):
        with pytest.raises(DataError):
            shear_matrix(*g)


# --------------------------------------------------------------------------- grid symmetries


class TestGridSymmetries:
    def test_rotate90_exact_and_agrees_with_rotate_g(self):
        g1, g2 = _random_g(202, 100)
        for k in range(-3, 8):
            r1, r2 = rotate90_g(g1, g2, k)
            s = 1.0 if k % 2 == 0 else -1.0
            assert np.array_equal(r1, s * g1) and np.array_equal(r2, s * g2)
            w1, w2 = rotate_g(g1, g2, k * np.pi / 2)
            np.testing.assert_allclose(r1, w1, atol=1e-14)
            np.testing.assert_allclose(r2, w2, atol=1e-14)

    def test_mirror_is_an_exact_involution_keeping_dtype(self):
        g = np.array([0.25, -0.125], np.float32)
        m1, m2 = mirror_g(g[0], g[1])
        assert m1 == g[0] and m2 == -g[1] and m2.dtype == np.float32
        assert mirror_g(*mirror_g(0.3, -0.2)) == (0.3, -0.2)

    def test_d4_signs_compose_mirror_then_rotation(self):
        for k in range(8):
            for f in (False, True):
                s1, s2 = d4_g_signs(k, f)
                a, b = mirror_g(0.3, -0.2) if f else (0.3, -0.2)
                assert (s1 * 0.3, s2 * -0.2) == rotate90_g(a, b, k)
                assert {s1, s2} <= {1.0, -1.0}

    @pytest.mark.parametrize("mirror", [False, True])
    @pytest.mark.parametrize("k", [0, 1, 2, 3])
    def test_d4_signs_on_galsim_images(self, k, mirror):
        """np.rot90 (either sense) and a flip of the rows of a GalSim image of g: the
        measured g of the transformed image is d4_g_signs(k, mirror) ⊙ the measured g."""
        g1, g2 = 0.2, -0.3
        arr = _draw(galsim.Gaussian(sigma=0.8).shear(g1=g1, g2=g2))
        h1, h2 = _measured_g(arr)
        assert (h1, h2) == pytest.approx((g1, g2), abs=1e-4)
        out = np.rot90(arr[::-1, :] if mirror else arr, k)
        m1, m2 = _measured_g(out)
        s1, s2 = d4_g_signs(k, mirror)
        assert (m1, m2) == pytest.approx((s1 * h1, s2 * h2), abs=1e-12)

    def test_mirror_of_columns_also_conjugates(self):
        g1, g2 = 0.15, 0.35
        arr = _draw(galsim.Gaussian(sigma=0.8).shear(g1=g1, g2=g2))
        assert _measured_g(arr[:, ::-1]) == pytest.approx(mirror_g(*_measured_g(arr)),
                                                          abs=1e-12)


# --------------------------------------------------------------------------- RadioLensfit2


class TestRadioLensfitFrame:
    def test_conversions_are_inverse_and_conjugate(self):
        g1, g2 = _random_g(203, 200)
        e1, e2 = g_to_radiolensfit(g1, g2)
        assert np.array_equal(e1, g1) and np.array_equal(e2, -g2)
        h1, h2 = g_from_radiolensfit(e1, e2)
        assert np.array_equal(h1, g1) and np.array_equal(h2, g2)

    @pytest.mark.parametrize("g", [(0.3, 0.0), (0.0, 0.3), (0.2, -0.25), (-0.1, 0.4)])
    def test_galsim_profile_orientation_east_of_north(self, g):
        """A GalSim profile sheared by g (radioshear's frame, x West): its moments in
        (l, m) = (-x, y), orientation measured from East towards North, give
        RadioLensfit2's e, and g_from_radiolensfit(e) = g."""
        arr = _draw(galsim.Gaussian(sigma=0.8).shear(g1=g[0], g2=g[1]))
        _, _, ixx, iyy, ixy = _moments(arr)
        qll, qmm, qlm = ixx, iyy, -ixy  # l = -x, m = y
        chi = np.hypot(qll - qmm, 2 * qlm) / (qll + qmm)
        theta_en = 0.5 * np.arctan2(2 * qlm, qll - qmm)  # from East (l) towards North (m)
        mod = np.hypot(*chi_to_g(chi, 0.0))
        e1, e2 = mod * np.cos(2 * theta_en), mod * np.sin(2 * theta_en)
        h = _measured_g(arr)  # the same moments in radioshear's frame
        assert h == pytest.approx(g, abs=1e-4)
        assert g_from_radiolensfit(e1, e2) == pytest.approx(h, abs=1e-12)
        assert g_to_radiolensfit(*h) == pytest.approx((e1, e2), abs=1e-12)

    def test_radiolensfit_matrix_and_scale_length(self):
        """RadioLensfit2's profile f(|Ã (l, m)| / α_RLF), Ã = [[1-e1, -e2], [-e2, 1+e1]],
        is radioshear's f(|S⁻¹ (x, y)| / α) with e = g_to_radiolensfit(g) and
        α = scale_from_radiolensfit(α_RLF, e)."""
        rng = np.random.default_rng(204)
        g1, g2 = _random_g(205, 50, gmax=0.9)
        for a, b in zip(g1, g2, strict=True):
            e1, e2 = g_to_radiolensfit(a, b)
            alpha_rlf = 0.7
            alpha = scale_from_radiolensfit(alpha_rlf, e1, e2)
            assert scale_to_radiolensfit(alpha, a, b) == pytest.approx(alpha_rlf, rel=1e-14)
            x, y = rng.normal(size=(2, 20))
            at = np.array([[1 - e1, -e2], [-e2, 1 + e1]])
            r_rlf = np.hypot(*(at @ np.stack([-x, y]))) / alpha_rlf
            r_rs = np.hypot(*(np.linalg.inv(shear_matrix(float(a), float(b)))
                              @ np.stack([x, y]))) / alpha
            np.testing.assert_allclose(r_rlf, r_rs, rtol=1e-12)
