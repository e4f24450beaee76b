"""The envelope's face term (calibration/envelope.py): the MLI's BRDF against Mitsuba's own
evaluation of the BSDF the scenes render it with, the face's share of a spot's pixels
against the plate's geometry, and the cap it sets against ``oct_table.exposure_cap_s``."""

import dataclasses
import math

import numpy as np
import pytest

from avgsim.calibration.envelope import (
    envelope,
    face_fraction,
    face_sun_e_per_s,
    material_brdf,
    plate_sun_e_per_s,
)
from avgsim.calibration.oct_table import exposure_cap_s
from avgsim.scenes import MATERIALS
from avgsim.scenes.spacecraft import material_bsdf
from avgsim.sim.description import shipped_sensor
from helpers import TOL

OE = shipped_sensor("oe")


def _mitsuba_brdf(name, band, incidence_deg, view_deg):
    """Mitsuba's BSDF eval (it returns f cos(theta_o)) with the sun and the view in one
    plane on opposite sides of the normal."""
    from avgsim.render.trace import use_variant

    use_variant()  # LLVM located first (avgsim.llvm), then Mitsuba and Dr.Jit imported
    import drjit as dr
    import mitsuba as mi

    bsdf = mi.load_dict(material_bsdf(name, band))
    i, o = math.radians(incidence_deg), math.radians(view_deg)
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(-math.sin(i), 0.0, math.cos(i))
    si.n = mi.Normal3f(0.0, 0.0, 1.0)
    si.sh_frame = mi.Frame3f(si.n)
    value = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(math.sin(o), 0.0, math.cos(o)))
    return float(value[0][0]) / math.cos(o)


@pytest.mark.parametrize("band", [808.0, 850.0])
@pytest.mark.parametrize("name", sorted(MATERIALS))
def test_the_materials_brdf_is_the_one_mitsuba_renders(name, band):
    for i_deg, o_deg in ((0.0, 15.0), (15.0, 15.0), (45.0, 0.0), (30.0, 10.0), (60.0, 20.0),
                         (10.0, 40.0), (0.0, 0.0)):  # fmt: skip
        want = _mitsuba_brdf(name, band, i_deg, o_deg)
        got = material_brdf(name, band, i_deg, o_deg)
        assert got == pytest.approx(want, rel=1e-4), (name, band, i_deg, o_deg)


def test_the_brdf_refuses_what_it_cannot_evaluate():
    with pytest.raises(ValueError, match="unknown material 'gold'"):
        material_brdf("gold", 850.0, 0.0, 10.0)
    with pytest.raises(ValueError, match="view_deg is 90"):
        material_brdf("mli", 850.0, 0.0, 90.0)
    with pytest.raises(ValueError, match=r"material_brdf\(\): black has reflectances at .* 900"):
        material_brdf("black", 900.0, 0.0, 10.0)
    for bad in ({850.0: -1.0, 808.0: -1.0}, {850.0: 0.1}, {850.0: math.nan, 808.0: 0.1}):
        with pytest.raises(ValueError, match=r"plate_sun_e_per_s\(\): the reflectance at"):
            plate_sun_e_per_s(OE, reflectance=bad)
        with pytest.raises(ValueError, match=r"envelope\(\): the reflectance at .* 0 to 1"):
            envelope(OE, ranges_m=[10.0], plate_reflectance=bad)
    with pytest.raises(ValueError, match=r"envelope\(\): the reflectance at 808 nm is 1.5"):
        envelope(OE, ranges_m=[10.0], plate_reflectance={850.0: 0.5, 808.0: 1.5})


def test_the_face_is_the_plate_radiometry_with_its_brdf():
    # a diffuse face of the plate's reflectance is the plate; MLI near the mirror direction
    # is ~100x the 3% plate (rho / pi = 0.0095 against ~0.9 sr^-1)
    plate = plate_sun_e_per_s(OE, incidence_deg=20.0)
    assert face_sun_e_per_s(OE, "black", incidence_deg=20.0, view_deg=5.0) == pytest.approx(
        plate, rel=TOL["roundoff_long"]
    )
    ratio = face_sun_e_per_s(OE, "mli", incidence_deg=0.0, view_deg=15.0) / plate_sun_e_per_s(OE)
    brdf = np.mean([material_brdf("mli", b, 0.0, 15.0) for b in (808.0, 850.0)])
    assert ratio == pytest.approx(brdf * math.pi / 0.03, rel=0.01)
    assert face_sun_e_per_s(OE, "none", incidence_deg=0.0, view_deg=15.0) == 0.0


@pytest.mark.parametrize("blur", [0.0, 0.2, 0.4, 1.3])
def test_the_face_share_is_the_blurred_pixels_beyond_the_edge(blur):
    """Against a Monte Carlo of the pixel's footprint (uniform) blurred by a uniform disc:
    the share of light that comes from beyond the edge (4 sigma of 200,000 draws)."""
    fl, r = 1000.0, 100.0
    rng = np.random.default_rng(7)
    n = 200_000
    u = rng.uniform(-0.5, 0.5, n)
    rho, phi = blur * np.sqrt(rng.uniform(0.0, 1.0, n)), rng.uniform(0.0, 2 * np.pi, n)
    x = u + rho * np.cos(phi)
    for g in (-1.0, -0.3, 0.0, 0.2, 0.45, 0.7, 2.0):
        edge = (1.5 + g) * r / fl  # the pixel's centre 1.5 px from the spot's
        got = float(face_fraction(edge, [1.5], [blur], fl, [r])[0])
        want = float(np.mean(x > g))
        sigma = math.sqrt(max(want * (1 - want), 1.0 / n) / n)
        assert abs(got - want) <= 4 * sigma + 2e-4, (g, got, want)
    # no blur: the pixel's width alone, a linear ramp
    if blur == 0.0:
        got = face_fraction(0.2, [1.5, 1.75, 2.0, 2.5], [0.0] * 4, 1000.0, [100.0] * 4)
        np.testing.assert_allclose(got, [0.0, 0.25, 0.5, 1.0], atol=1e-12)


def test_the_cap_drops_where_the_face_enters_a_spots_reach():
    """Two cm plates (the CW design's) let the MLI into the LRT's reach before 15 cm ones
    do, and there the cap is the face's, exposure_cap_s of its sun."""
    wide = envelope(OE, ranges_m=np.geomspace(20.0, 3000.0, 60))
    narrow_targets = {
        role: dataclasses.replace(t, plate_margin_m=0.02) for role, t in OE.targets.items()
    }
    narrow = envelope(
        dataclasses.replace(OE, targets=narrow_targets), ranges_m=np.geomspace(20.0, 3000.0, 60)
    )

    def first_face(ds):
        share = ds["face_share"].values
        return float(ds["range_m"].values[np.argmax(share > 0)])

    assert first_face(narrow) < 0.5 * first_face(wide)
    for ds in (wide, narrow):
        full = ds["face_share"].values >= 1.0
        assert full.any()
        face = float(ds["face_sun_e_per_s"])
        want = min(0.01, float(exposure_cap_s(OE.imager, face)))
        np.testing.assert_allclose(ds["exposure_cap_s"].values[full], want, rtol=1e-12)
        clear = ds["face_share"].values == 0.0
        np.testing.assert_allclose(
            ds["sun_e_per_s"].values[clear], float(ds["plate_sun_e_per_s"]), rtol=1e-12
        )
    # no face, no drop
    bare = envelope(OE, ranges_m=np.geomspace(20.0, 3000.0, 60), face="none")
    assert np.all(bare["exposure_cap_s"].values == bare["exposure_cap_s"].values[0])
    with pytest.raises(ValueError, match="face is 'tin'"):
        envelope(OE, ranges_m=[10.0], face="tin")


def test_the_plate_edge_is_the_rendered_plates_edge_seen_from_the_sensor():
    """Against the plate mesh the renderer builds (scenes.target_meshes), its corners and
    the reflectors projected through the camera at 60 m, at tilts and azimuths: the signed
    distance of each reflector to the plate's image, in metres at the target, and the
    absorbing mount of each window as the floor."""
    from avgsim.calibration.envelope import plate_edge_m
    from avgsim.calibration.tasks import tilted_pose
    from avgsim.scenes import CornerCube
    from avgsim.scenes.cornercube import MOUNT_RADIUS

    r = 60.0
    for margin in (0.0, 0.02, 0.15):
        sensor = OE.replace(
            targets={
                role: dataclasses.replace(t, plate_margin_m=margin)
                for role, t in OE.targets.items()
            }
        )
        meshes = sensor.geometry(CornerCube(0.01, kind="solid_metal"))(850.0)
        for tilt, azimuth in ((0.0, 0.0), (15.0, 45.0), (15.0, 200.0), (8.0, 290.0)):
            R, t = tilted_pose(r, tilt, azimuth)
            for role, optics in sensor.targets.items():
                plate = next(m for m in meshes if m.name == f"{role}_plate")
                c = sensor.camera.project(plate.vertices @ R.T + t)
                q = sensor.camera.project(optics.target.p_target @ R.T + t)
                # signed distance to the convex quadrilateral, pixels, then metres
                edges = np.roll(c, -1, axis=0) - c
                n = np.stack([-edges[:, 1], edges[:, 0]], -1)
                n /= np.linalg.norm(n, axis=-1, keepdims=True)
                n *= np.sign(np.sum(n * (c.mean(axis=0) - c), axis=-1))[:, None]
                d = np.einsum("ej,kej->ke", n, q[:, None, :] - c[None]).min(axis=1)
                mount = MOUNT_RADIUS * 0.5 * optics.target.reflector_diameter
                want = np.maximum(d * r / sensor.camera.fl, mount * math.cos(math.radians(tilt)))
                got = plate_edge_m(optics, R, [r])[0]
                # the mesh sits a hair (0.1% of a cube depth + 10 um) behind the vertices
                assert got == pytest.approx(want.min(), abs=2e-5), (margin, tilt, azimuth, role)


def test_a_merged_pattern_peaks_where_its_spots_add():
    """``pattern_peak``: point spots on one point put all of them in one pixel but on a
    pixel corner, where a quarter; a compact pattern's least, most and mean brightest pixel
    against a dense search (16 x 16 phases, corners included, the 4 x 4 pixels about the
    pattern, the fine quadrature): the least within 10% of it; spread
    patterns take the brightest reflector's own peak."""
    from avgsim.calibration.envelope import pattern_peak, peak_pixel_fraction, pixel_fraction

    n = np.array([[1.0e4, 2.0e4, 3.0e4, 4.0e4]])
    same = np.zeros((1, 4, 2))
    worst, best, mean = pattern_peak(n, np.full((1, 4), 1e-6), np.array([1e-6]), same)
    np.testing.assert_allclose([worst[0], best[0]], [n.sum() / 4, n.sum()], rtol=1e-6)
    np.testing.assert_allclose(mean[0], n.sum(), rtol=1e-6)  # the midpoints: inside a pixel
    rng = np.random.default_rng(3)
    u = np.arange(16) / 16.0
    dense = np.stack(np.meshgrid(u, u), -1).reshape(-1, 2)
    pixels = np.stack(np.meshgrid(np.arange(-1, 3), np.arange(-1, 3)), -1).reshape(-1, 2)
    for _ in range(3):
        q = rng.uniform(-0.8, 0.8, (1, 4, 2))
        a, b = np.full((1, 4), rng.uniform(0.05, 0.4)), np.array([rng.uniform(0.1, 0.6)])
        worst, best, mean = pattern_peak(n, a, b, q)
        qc = q[0] - q[0].mean(axis=0)
        offset = qc[None, None] + dense[:, None, None] - pixels[None, :, None]
        peaks = np.einsum("pcn,n->pc", pixel_fraction(a[0], b[0], offset), n[0]).max(axis=1)
        single_b, _ = peak_pixel_fraction(a[0], np.full(4, b[0]))
        true_low = peaks.min()
        # the least over a 1/16 grid is itself a few percent above the true least, which
        # the search's 1/32 px steps can find
        assert 0.90 * true_low <= worst[0] <= 1.10 * true_low, (worst[0], true_low)
        assert 0.97 * max(peaks.max(), float(np.max(n[0] * single_b))) <= best[0]
        assert best[0] <= max(peaks.max(), float(np.max(n[0] * single_b))) * (1 + 2e-3)
        assert abs(mean[0] - peaks.mean()) <= 0.03 * peaks.mean()
    # far apart: each reflector alone
    far = np.array([[[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]]])
    a, b = np.full((1, 4), 0.3), np.array([0.4])
    worst, best, _ = pattern_peak(n, a, b, far)
    single_b, single_w = peak_pixel_fraction(a[0], np.full(4, 0.4))
    np.testing.assert_allclose([worst[0], best[0]], [4e4 * single_w[3], 4e4 * single_b[3]])


@pytest.mark.parametrize(("a", "b"), [(0.05, 0.4), (0.3, 0.2), (0.8, 0.5), (3.0, 1.0)])
def test_the_mean_peak_is_the_brightest_pixel_over_random_phases(a, b):
    """``mean_peak_fraction`` against the brightest of the 3 x 3 pixels about a spot placed
    uniformly at random on a pixel (400 phases, the fine quadrature): within the
    sampling's 4 sigma and the phase grid's rule; between the corner and the centre."""
    from avgsim.calibration.envelope import mean_peak_fraction, peak_pixel_fraction, pixel_fraction

    rng = np.random.default_rng(11)
    phases = rng.uniform(-0.5, 0.5, (400, 2))
    around = np.stack(np.meshgrid(np.arange(-1, 2), np.arange(-1, 2)), -1).reshape(-1, 2)
    peaks = pixel_fraction(a, b, phases[:, None, :] - around[None]).max(axis=1)
    got = float(mean_peak_fraction(a, b))
    sigma = float(peaks.std()) / math.sqrt(peaks.size)
    assert abs(got - peaks.mean()) < 4 * sigma + 0.01 * peaks.mean()
    best, worst = peak_pixel_fraction(a, b)
    assert float(worst) * (1 - 1e-9) <= got <= float(best) * (1 + 1e-9)  # flat when large


def test_the_mean_phase_moves_the_limits_outward_and_is_refused_misspelt():
    worst = envelope(OE, ranges_m=np.geomspace(50.0, 600.0, 80))
    mean = envelope(OE, ranges_m=np.geomspace(50.0, 600.0, 80), phase="mean")
    assert mean.attrs["phase"] == "mean" and worst.attrs["phase"] == "worst"
    assert np.all(mean["max_acquired_range_m"].values >= worst["max_acquired_range_m"].values)
    assert np.all(mean["margin"].values >= worst["margin"].values * (1 - 1e-12))
    np.testing.assert_allclose(
        mean["margin"], mean["peak_e_mean"] * OE.imager.gain / mean["threshold_dn"], rtol=1e-12
    )
    with pytest.raises(ValueError, match="phase is 'typical'"):
        envelope(OE, ranges_m=[10.0], phase="typical")
