"""Imager: closed-form electron counts, photon transfer (EMVA 1288), clipping, determinism."""

import numpy as np
import pytest

from avgsim.optics import photon_energy, qe
from avgsim.optics.camera import CameraModel
from avgsim.optics.imager import ImagerModel
from helpers import TOL

CAM = CameraModel.pinhole(3643.0, transmittance={808.0: 0.85, 850.0: 0.9})
QUIET = dict(
    read_noise=0.0, dark_current=0.0, prnu=0.0, dsnu=0.0, hot_pixel_fraction=0.0, shot_noise=False
)


def test_uniform_radiance_gives_the_closed_form_electron_count():
    im = ImagerModel(**QUIET)
    L, t = 2.0e-3, 1.5e-3  # W m^-2 sr^-1, s
    e = im.signal_electrons(np.full((1024, 1024), L), 850.0, t, CAM)
    # Centre pixel of a pinhole: solid angle 1 / FL^2 (small-angle), pupil pi D^2 / 4.
    D = CAM.fl * CAM.pixel_pitch / CAM.f_number
    expected = L * np.pi * D**2 / 4 / CAM.fl**2 * 0.9 * qe(850.0) * t / photon_energy(850.0)
    assert e[512, 512] == pytest.approx(expected, rel=TOL["pinhole_electrons_rel"])
    # Off axis the pixel solid angle falls as cos^3 of the field angle.
    theta = np.arctan(np.hypot(511.5, 511.5) / CAM.fl)
    assert e[0, 0] / e[512, 512] == pytest.approx(
        np.cos(theta) ** 3, rel=TOL["pinhole_falloff_rel"]
    )
    # And with no noise the frame is the electrons through gain and offset, rounded.
    im_no_noise = ImagerModel(**QUIET, gain=0.05, offset=4.0)
    frame = im_no_noise.read_out(np.full((1024, 1024), 1000.0, np.float32), t, seed=1)
    assert np.all(frame == round(1000.0 * 0.05 + 4.0))


def test_photon_transfer_recovers_gain_and_read_noise():
    """EMVA 1288 mean-variance method on simulated flat-field pairs: the variance of the
    difference of two frames (fixed patterns cancel) against the mean, minus the 1/12 DN^2
    of quantisation; slope = gain, intercept = (gain * read noise)^2. Within 2%."""
    gain, read = 0.5, 4.0  # DN/e-, e-: a high-gain setting resolves the read noise in 8 bits
    im = ImagerModel(
        full_well=500.0,
        gain=gain,
        read_noise=read,
        offset=10.0,
        dark_current=0.0,
        prnu=0.01,
        dsnu=3.0,
        hot_pixel_fraction=0.0,
    )
    means, variances = [], []
    for level in np.linspace(20.0, 400.0, 12):
        signal = np.full((1024, 1024), level, np.float32)
        a = im.read_out(signal, 1e-3, seed=[7, int(level), 0]).astype(float)
        b = im.read_out(signal, 1e-3, seed=[7, int(level), 1]).astype(float)
        means.append(0.5 * (a.mean() + b.mean()) - 10.0)
        variances.append(np.var(a - b) / 2.0 - 1.0 / 12.0)
    slope, intercept = np.polyfit(means, variances, 1)
    assert slope == pytest.approx(gain, rel=TOL["photon_transfer_rel"])
    assert np.sqrt(intercept) / slope == pytest.approx(read, rel=TOL["photon_transfer_rel"])


def test_saturation_clipping_and_offset():
    im = ImagerModel()
    zero = im.read_out(np.zeros((1024, 1024), np.float32), 1e-3, seed=0)
    assert abs(np.median(zero) - round(im.offset)) <= 1
    full = im.read_out(np.full((1024, 1024), 1e9, np.float32), 1e-3, seed=0)
    assert np.all(full == 255)
    # Full-well clipping: above the full well, electrons stop; the DN is full_well * gain + offset.
    im2 = ImagerModel(**QUIET, full_well=1000.0, gain=0.1, offset=5.0)
    f = im2.read_out(np.full((1024, 1024), 5000.0, np.float32), 1e-3, seed=0)
    assert np.all(f == 105)


def test_blooming_conserves_charge_down_the_column():
    im = ImagerModel(**QUIET, full_well=1000.0, gain=0.1, offset=0.0, blooming=True)
    signal = np.zeros((1024, 1024), np.float32)
    signal[100, 50] = 3500.0  # 2.5 full wells too many
    f = im.read_out(signal, 1e-3, seed=0)
    assert f[100:104, 50].tolist() == [100, 100, 100, 50]
    assert f[99, 50] == 0 and f[100, 49] == 0


def test_same_seed_same_frame_and_fixed_patterns_stay():
    im = ImagerModel()
    s = np.full((1024, 1024), 3000.0, np.float32)
    a = im.read_out(s, 1e-3, seed=3)
    np.testing.assert_array_equal(a, im.read_out(s, 1e-3, seed=3))
    b = im.read_out(s, 1e-3, seed=4)
    assert not np.array_equal(a, b)
    # PRNU is fixed: the sum of two frames has more spatial variance than their difference.
    sa, sb = a.astype(float), b.astype(float)
    assert np.var(sa + sb) > 1.1 * np.var(sa - sb)


def test_frame_pair_is_linear_in_the_laser_power():
    im = ImagerModel(**QUIET, gain=0.02)
    L = np.full((1024, 1024), 0.3, np.float32)  # ~1000 e- in 2 ms
    layers = {"laser.850": L, "laser.808": 0.01 * L, "sun.850": 0.2 * L, "sun.808": 0.2 * L}
    fg1, bg1 = im.frame_pair(layers, CAM, fg_power_w=1.0, bg_power_w=1.0, exposure_s=2e-3)
    fg2, _ = im.frame_pair(layers, CAM, fg_power_w=2.0, bg_power_w=1.0, exposure_s=2e-3)
    # the sun is seen in both bands of the camera's filter, each at its own QE
    sun = im.signal_electrons(0.2 * L, 850.0, 2e-3, CAM) + im.signal_electrons(
        0.2 * L, 808.0, 2e-3, CAM
    )
    e1 = im.signal_electrons(L, 850.0, 2e-3, CAM) + sun
    e2 = im.signal_electrons(2.0 * L, 850.0, 2e-3, CAM) + sun
    g = float(np.float32(0.02))  # the gain as the imager stores it
    for fg, e in ((fg1, e1), (fg2, e2)):
        np.testing.assert_allclose(fg, np.floor(e.astype(float) * g + 3.5), atol=TOL["dn_rounding"])
    assert fg1.mean() > bg1.mean()


def test_windowed_read_out_has_the_full_frames_statistics_inside_and_dark_outside():
    """read_pair_windows composes and reads out the ROIs alone: inside, the mean electrons
    are the full pair's, and over many pixels the DN mean and spread are the full frames'
    (other noise draws, the same distribution); outside, every pixel is the noiseless dark
    level, round(offset + gain * dark_current * t)."""
    im = ImagerModel(dark_current=4000.0, offset=3.0)
    t = 2e-3
    rng = np.random.default_rng(5)
    layers = {
        "laser.850": np.full((1024, 1024), 0.4, np.float32),  # ~100 DN
        "laser.808": np.full((1024, 1024), 0.1, np.float32),
        "sun.850": rng.uniform(0.0, 2e-4, (1024, 1024)).astype(np.float32),
    }
    kw = dict(fg_power_w=2.0, bg_power_w=1.5, exposure_s=t)
    boxes = [
        (100, 200, 179, 259),
        (700, 650, 759, 739),
        (1000, 1000, 1100, 1100),
    ]  # the last clipped
    fg, bg, means = im.read_pair_windows(layers, CAM, boxes, seed=9, **kw)
    full_means = im.pair_electrons(layers, CAM, **kw)
    full_fg, full_bg = im.frame_pair(layers, CAM, seed=9, **kw)
    dark_dn = int(np.floor(4000.0 * t * im.gain + 3.0 + 0.5))
    inside = np.zeros((1024, 1024), bool)
    for x0, y0, x1, y1 in boxes:
        inside[y0 : y1 + 1, x0 : x1 + 1] = True
    for e, e_full, frame, frame_full in zip(
        means, full_means, (fg, bg), (full_fg, full_bg), strict=True
    ):
        np.testing.assert_allclose(e[inside], e_full[inside], rtol=TOL["float32"])
        assert np.all(e[~inside] == 0)
        assert np.all(frame[~inside] == dark_dn)
        a, b = frame[inside].astype(float), frame_full[inside].astype(float)
        assert not np.array_equal(a, b)  # independent draws...
        assert abs(a.mean() - b.mean()) < 4 * np.hypot(a.std(), b.std()) / np.sqrt(a.size)
        # ...of the same distribution
        assert a.std() == pytest.approx(b.std(), rel=TOL["window_noise_std_rel"])
    again = im.read_pair_windows(layers, CAM, boxes, seed=9, **kw)
    assert np.array_equal(again[0], fg) and np.array_equal(again[1], bg)


def test_ambient_light_is_the_same_in_both_exposures():
    """One camera behind one dual-band filter takes both exposures: the sun (any band it is
    rendered in) adds the same electrons to the foreground and the background, so without
    laser light their difference is noise about zero; the laser is seen in its band only."""
    im = ImagerModel(gain=0.01)
    rng = np.random.default_rng(5)
    sun850 = rng.uniform(0.5, 1.0, (1024, 1024)).astype(np.float32)
    sun808 = rng.uniform(0.5, 1.0, (1024, 1024)).astype(np.float32)
    zero = np.zeros((1024, 1024), np.float32)
    layers = {"laser.850": zero, "laser.808": zero, "sun.850": sun850, "sun.808": sun808}
    t = 1e-3
    fg, bg = im.frame_pair(layers, CAM, fg_power_w=1.0, bg_power_w=1.0, exposure_s=t, seed=2)
    expected = (
        im.signal_electrons(sun850, 850.0, t, CAM) + im.signal_electrons(sun808, 808.0, t, CAM)
    ).astype(float) * im.gain + im.offset
    for frame in (fg, bg):
        assert frame.mean() == pytest.approx(expected.mean(), rel=TOL["frame_mean_rel"])
    d = fg.astype(float) - bg.astype(float)
    # zero mean within 5 standard errors; the spread is the two frames' noise
    assert abs(d.mean()) < 5 * d.std() / np.sqrt(d.size)
    # a laser in one band appears in its exposure only
    layers["laser.850"] = sun850
    fg2, bg2 = im.frame_pair(layers, CAM, fg_power_w=1.0, bg_power_w=1.0, exposure_s=t, seed=2)
    np.testing.assert_array_equal(bg2, bg)
    laser_dn = im.signal_electrons(sun850, 850.0, t, CAM).mean() * im.gain
    assert fg2.mean() - fg.mean() == pytest.approx(laser_dn, rel=TOL["frame_laser_dn_rel"])


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (
            lambda im: im.signal_electrons(-np.ones((2, 2)), 850.0, 1e-3, CAM),
            ValueError,
            "negative",
        ),
        (
            lambda im: im.signal_electrons(np.full((2, 2), np.nan), 850.0, 1e-3, CAM),
            ValueError,
            "NaN",
        ),
        (lambda im: im.signal_electrons(np.ones((2, 2)), 850.0, 0.0, CAM), ValueError, "exposure"),
        (
            lambda im: im.signal_electrons(np.ones((2, 2)), 830.0, 1e-3, CAM),
            ValueError,
            "transmittance",
        ),
        (lambda im: im.read_out(np.ones((10, 10), np.float32), 1e-3, 0), ValueError, "shape"),
        (lambda im: ImagerModel(read_noise=-1.0), ValueError, "read_noise"),
        (lambda im: ImagerModel(gain=0.0), ValueError, "gain"),
    ],
)
def test_bad_input(call, error, match):
    with pytest.raises(error, match=match):
        call(ImagerModel())


def test_diffraction_psf_spreads_but_conserves_charge():
    im = ImagerModel(**QUIET, gain=0.05, offset=0.0, psf=True)
    signal = np.zeros((1024, 1024), np.float32)
    signal[500, 500] = 4000.0
    f = im.read_out(signal, 1e-3, seed=0, wavelength_nm=850.0, f_number=8.0, pixel_pitch=5.5e-6)
    # sigma = 0.42 lambda N / pitch = 0.52 px: most charge stays, some reaches the neighbours
    assert 0 < f[500, 501] < f[500, 500]
    assert abs(f.astype(float).sum() - 4000.0 * 0.05) < 10  # rounding of ~25 pixels


@pytest.mark.slow
def test_optics_and_scenes_do_not_import_the_renderer():
    import subprocess
    import sys

    code = (
        "import sys, avgsim.optics, avgsim.optics.camera, avgsim.optics.imager, avgsim.scenes\n"
        "avgsim.scenes.CornerCube(0.01, metal='Al').meshes()\n"
        "print([m for m in ('mitsuba', 'drjit') if m in sys.modules])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, -1e-9, -1e30])
@pytest.mark.parametrize("where", [(0, 0), (511, 700), (1023, 1023)])
def test_radiance_that_is_not_finite_or_is_negative_is_refused(bad, where):
    """One bad pixel anywhere in a layer: the function names what is wrong; a layer of
    zeros is read."""
    cam, im = CameraModel.default(), ImagerModel()
    L = np.zeros((1024, 1024), np.float32)
    assert not im.signal_electrons(L, 850.0, 1e-3, cam).any()
    L[where] = bad
    with pytest.raises(ValueError, match=r"signal_electrons\(\): radiance must be finite"):
        im.signal_electrons(L, 850.0, 1e-3, cam)
    with pytest.raises(ValueError, match="radiance must be finite"):
        im.frame_pair({"laser.850": L}, cam, fg_power_w=1.0, bg_power_w=1.0, exposure_s=1e-3)
