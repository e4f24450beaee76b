"""Lens distortion: a simulated campaign fitted with mrcal recovers the true lens, and eq 4's
correction derived from the fit makes eqs 3-5 agree with it."""

import numpy as np
import pytest

from avgsim.calibration.lens import SPLINED, lens_study
from avgsim.optics.camera import CameraModel
from helpers import TOL

# The tests of the one simulated campaign (the module's xdist group keeps them on one
# worker, which runs it once).
pytestmark = pytest.mark.xdist_group("lens_drawn_study")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return lens_study(
        out=tmp_path_factory.mktemp("lens"), lensmodels=("LENSMODEL_OPENCV8", SPLINED)
    )


@pytest.mark.slow
def test_fits_recover_the_true_lens(study):
    for name, fit in study.fits.items():
        assert fit.diff_median_px < TOL["lens_fit_median_px"], name  # the target
        assert fit.rms_px < 0.05  # centroid noise of the drawn dots
        assert fit.uncertainty_median_px < 0.05
    fit = study.fits["LENSMODEL_OPENCV8"]
    # k1 alone, which OPENCV8's rational terms trade against k2-k6 at no cost in projection
    # (diff_median above): over campaign seeds 1-5 it comes out 3.4-4.4% low, a bias of the
    # parametrization, not noise, so 5% was met by a margin of one seed's luck; 10%.
    k1 = fit.fitted.intrinsics()[1][4]
    assert k1 == pytest.approx(CameraModel.default().intrinsics[4], rel=TOL["opencv8_k1_rel"])


@pytest.mark.slow
def test_eq4_correction_from_the_fit_matches_the_true_lens(study):
    fl = CameraModel.default().fl
    before, after = study.azel_before_urad, study.azel_after_urad
    assert before.max() > 100.0  # uncorrected: the barrel distortion, over a pixel at corners
    assert after.max() < 1e6 * TOL["lens_iload_max_px"] / fl  # corrected, everywhere
    assert np.median(after) < 1e6 * 0.02 / fl


@pytest.mark.slow
def test_the_campaign_is_seeded(study):
    again = lens_study(lensmodels=("LENSMODEL_OPENCV8",))
    fit = study.fits["LENSMODEL_OPENCV8"]
    np.testing.assert_array_equal(
        again.fits["LENSMODEL_OPENCV8"].fitted.intrinsics()[1], fit.fitted.intrinsics()[1]
    )
