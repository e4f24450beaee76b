"""Independent reference implementations the tests compare the pipeline against."""

import base64
import dataclasses
import json
import math
import re
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.special import erf
from scipy.stats import chi2, norm

from avgsim.pipeline import SEGMENT_DTYPE
from avgsim.pipeline import messages as msg

# float32 unit roundoff (2^-24): the precision Mitsuba traces rays in.
U_FLOAT32 = 2.0**-24
# float64 machine epsilon (2^-52 = 2.2e-16): the unit of the float64 roundoff tolerances.
EPS = float(np.finfo(np.float64).eps)

# Tolerances, in one place.
TOL = {
    # -- float64 roundoff ----------------------------------------------------------------------
    # Two float64 computations of one quantity, equal but for rounding. Each tolerance is EPS
    # times the roundoffs its route can gather: relative (rtol, rel), or absolute (atol, abs)
    # for quantities of order one (unit vectors, rotation-matrix and quaternion entries,
    # cosines, reflectances, angles in radians); a quantity of a known scale S takes
    # TOL[...] * S. A real bug (a wrong sign, term, factor or convention) is off by many orders
    # of magnitude more; none of these is loose enough to pass one.
    # A few operations on each side: a product, a norm, a quotient, a square root.
    "roundoff": 16 * EPS,  # 3.6e-15
    # A chain of them: 3x3 matrix products, trig functions of the angles they build.
    "roundoff_chain": 64 * EPS,  # 1.4e-14
    # Long routes (hundreds of operations: sums over pixels or many terms, a linear solve, an
    # FFT) or steps that amplify rounding by up to ~1e3 (arctan2, arcsin and arccos of
    # computed values, quaternions from near-degenerate matrices, small differences).
    "roundoff_long": 2**13 * EPS,  # 1.8e-12
    # An iteration's answer, converged to its own stopping tolerance (Gauss-Newton, brentq at
    # 1e-14, mrcal's iterative unprojection), and sums of thousands of transcendental terms.
    "roundoff_iterative": 2**20 * EPS,  # 2.3e-10
    # Rounding amplified up to ~1e6 or gathered over hundreds of steps: angles within 1e-3 rad
    # of gimbal lock, near-double polynomial roots, inverted ill-conditioned information
    # matrices, spreads or 1 - x of values far larger, roots found to a tolerance in another
    # variable, propagations composed of 100 steps, pixels through Newton's inverse of a
    # distortion, values stored once and computed again (an ILOAD's index, a table's node);
    # nine digits, absolute also for pixels and degrees of order 100.
    "roundoff_amplified": 2**23 * EPS,  # 1.9e-9
    # A least-squares fit of exact data (calibration.oct_table.fit_piecewise: quadratics in
    # range over 2-300 m, fitted in r / r_max and rescaled): the rounding of the solve,
    # amplified by the fit's conditioning and the rescaling to coefficients of 1e-5 to 3.
    "roundoff_least_squares": 2**26 * EPS,  # 1.5e-8
    # Unit directions normalised in float64: |d| - 1 is a few float64 roundoffs.
    "unit_norm_float64": 8 * EPS,
    # Time tags a simulation's float clock builds by adding steps of 0.05-0.2 s over seconds
    # to minutes (test_basilisk, test_paced): each sum rounds by ~1e-16 of its magnitude;
    # 1 ns, a millionth of the shortest step.
    "clock_s": 1e-9,
    # -- float32 roundoff ----------------------------------------------------------------------
    # Two computations of one quantity, one or both in float32 (the imager model's electron
    # arrays, Mitsuba's path weights): a few dozen float32 roundoffs of the product...
    "float32": 32 * U_FLOAT32,  # 1.9e-6
    # ...and a longer float32 chain: the imager's electrons (solid angle, pupil, transmittance,
    # QE, exposure and photon energy folded into a float32 factor), a render's radiance.
    "float32_long": 256 * U_FLOAT32,  # 1.5e-5
    # One image rendered from merged and from separate meshes of the same surfaces: the same
    # rays meet the same triangles, at float32 intersection distances that differ by their
    # roundoff, so each pixel's value moves by a few hundred float32 units (relative), and
    # pixels of nearly no light by float32 units of the brightest (absolute, of the maximum).
    "float32_intersection_rel": 2048 * U_FLOAT32,  # 1.2e-4
    "float32_intersection_of_max": 32 * U_FLOAT32,  # 1.9e-6
    # A float32 ray trace perturbs a direction by a few roundoffs per interaction (the
    # intersection, the face normal from float32 vertices, reflect/refract, the frame
    # change): allow 64 u over the 3-5 interactions of a corner-cube pass. A unit vector
    # delta radians off the exact retro direction has cosine 1 - delta^2 / 2.
    "retro_cos_float32": (64 * U_FLOAT32) ** 2 / 2,
    # -- eqs 3-5 (test_azel, test_camera) --------------------------------------------------------
    # Pixels -> Az/El -> pixels, and Az/El -> pixels -> Az/El, at any calibration the property
    # test draws (FL 500-20,000 px, k1 to +-0.2): eq 4's inverse is a Newton iteration
    # (RadialCorrection.invert, accepted at 1e-13 (1 + rho) in rho), which near fold-over
    # amplifies that; a millionth of a pixel, and 1e-9 rad (4e-6 px at FL 3643).
    "xy_roundtrip_px": 1e-6,
    "azel_roundtrip_rad": 1e-9,
    # mrcal's pinhole projection against eqs 3-5 (the camera model's axis mapping): two routes
    # to one direction, the one through mrcal's C code; 1e-9 rad (times FL in pixels).
    "camera_vs_flight_rad": 1e-9,
    # A pixel's solid angle as two planar triangles of its unprojected corners
    # (CameraModel.pixel_solid_angles) against the spherical closed form: off at second order
    # in the pixel's angular size, (1 / FL)^2 = 8e-8 at FL 3643 px; summed over the imager,
    # and the centre pixel against 1 / FL^2.
    "pixel_solid_angle_rel": 1e-6,
    # The mean r^2 of 2,000 thin-lens pupil samples against a uniform disc's R^2 / 2: r^2 is
    # uniform on [0, R^2], so the mean has a relative standard deviation of
    # 1 / sqrt(3 x 2000) = 1.3%; 5% is ~4 of them.
    "pupil_fill_rel": 0.05,
    # A .cameramodel file read back: mrcal writes the intrinsics to ~11 significant digits.
    "cameramodel_file_rel": 1e-9,
    # -- the flight centroid (test_centroid) ---------------------------------------------------
    # The flight centroid's bias over 16 sub-pixel positions, each the mean of 150 noisy
    # frames (standard error < 2e-3 px): 0.01 px is 5 of them, below the 0.014 px bias the
    # 8-bit rounding and the threshold leave undithered.
    "centroid_bias_px": 0.01,
    # -- printed tables (test_cli) -----------------------------------------------------------
    # `avgsim` prints Az/El to 4 decimals of a degree (rounding: 5e-5 deg) from pixels it
    # rounds to 0.0005 px (8e-6 deg at FL 3643); the cluster's mean to 0.1 DN; its X and Y are
    # sums of rounded pixels and printed rounded again: two half-units of 0.0005 px each.
    "printed_angle_deg": 1e-4,
    "printed_mean_dn": 0.05,
    "printed_centroid_px": 1e-3,
    # -- the Cramer-Rao bound ----------------------------------------------------------------
    # Pose errors against the Cramer-Rao bound: per cycle at most K sigma (a 5-sigma
    # event: probability 5.7e-7 for a range error, at most that for the attitude angle,
    # whose square is a weighted sum of three chi-square(1) variables of mean sigma^2);
    # over the cycles of a run, the sum of squared normalised errors below the 0.999
    # quantile of chi-square(n) (a one-dominant-axis attitude error has that tail, a
    # spread one a lighter one).
    "crlb_k": 5.0,
    "crlb_chi2_quantile": 0.999,
    # The RMS of a 3-component pose error over M = 1,500 noise draws against its Cramer-Rao
    # bound: the RMS has a relative standard deviation of about sqrt(1 / (6 M)) = 1.1%, and
    # 0.06 (absolute, on the ratio) is over 5 of them (test_refine).
    "crlb_rms_rel": 0.06,
    # The RMS range and attitude errors of the flight triple's solution over 2,000 noisy
    # draws against crlb_row (test_approach): one component's RMS is known to
    # sqrt(1 / (2 M)) = 1.6%, an efficient but nonlinear estimator adds its bias; 10%.
    "crlb_rms_mc_rel": 0.1,
    # refine_pose's reported covariance (the bound at each estimate, median over 1,500
    # draws) against the bound at the truth: the estimates move the bound by the pose error,
    # a few percent at most; entries near zero against 1e-3 of the largest.
    "covariance_at_estimate_rel": 0.05,
    "covariance_at_estimate_of_max": 1e-3,
    # pose_crlb against the Fisher information of central differences (h = 1e-7): their
    # truncation (h^2) and rounding (EPS / h = 2e-9) in the Jacobian, amplified by the
    # inverse of J^T J; entries near zero against 1e-6 of the largest.
    "finite_difference_rel": 1e-4,
    "finite_difference_of_max": 1e-6,
    # Each reflector's information recovered as a difference of two inverted covariances
    # (everyone's less the rest's), summed and inverted again: the rounding of inverses of
    # ill-conditioned 6 x 6 matrices (metres and radians), in a difference.
    "information_difference_rel": 1e-6,
    # -- pose solutions (test_inverse_perspective) -------------------------------------------
    # Newton's P3P ranges from 5,000 random starts, rounded to 1e-6 m to count the distinct
    # roots (ranges of ~1 m): against the closed form's, to the rounding and Newton's
    # stopping tolerance.
    "newton_roots_rel": 1e-5,
    # Eq 26's tolerance angle of a check spot moved by 5e-5 rad: |offset| to rounding, a
    # difference of directions ~0.1 rad (measured 7e-12); a millionth, as held.
    "tolerance_angle_rel": 1e-6,
    # A rotation_angle at every scale against scipy's: the matrices carry ~EPS each, so an
    # angle of 5e-10 rad (the smallest drawn) is known to EPS / 5e-10 = 4e-7 relative.
    "rotation_angle_rel": 1e-6,
    # -- the sensor's timing (test_basilisk, test_paced) --------------------------------------
    # The rate a Basilisk task steps the sensor at (the first call at or after each 0.1 s
    # exposure), over the ~3 s in Track: the first and last steps are each late by less than
    # a task period (at most 0.07 s), ~2% of the span; 5%.
    "task_rate_rel": 0.05,
    # A housekeeping time tag against the paced server's clock read after it arrives: the
    # client's receive loop on a loaded machine.
    "wall_clock_s": 0.5,
    # -- the imager (test_imager, test_cycle_bound) ---------------------------------------------
    # The centre pixel's electrons against L A T QE t / (h c / lambda) / FL^2: exact but for
    # the small-angle solid angle (2e-8) and float32 (1e-7) (measured 2e-8); 0.5%, as held...
    "pinhole_electrons_rel": 5e-3,
    # ...and the corner pixel's fall-off against cos^3 of its field angle (measured 2e-8).
    "pinhole_falloff_rel": 1e-3,
    # EMVA 1288 photon transfer on 12 simulated flat-field pairs of 1M pixels: the fitted gain
    # and read noise within 2% (PRNU and the 1/12 DN^2 of quantisation are removed).
    "photon_transfer_rel": 0.02,
    # One DN: the imager rounds in float32, so a value at a rounding boundary may go either way.
    "dn_rounding": 1,
    # Independent draws of one distribution over windows of ~11,000 pixels: a noise std's
    # relative standard deviation is 1 / sqrt(2 n) < 1%; 10%.
    "window_noise_std_rel": 0.1,
    # 300 window read-outs against 300 full read-outs, per bright pixel: each sample variance
    # has a relative standard deviation of sqrt(2 / 299) = 8%; 20%.
    "window_variance_rel": 0.2,
    # A frame's mean DN against the expected electrons through gain and offset: shot and read
    # noise average out over 1M pixels; what the expectation leaves out (the dark signal,
    # the fixed patterns, the rounding to DN) stays within 1%...
    "frame_mean_rel": 0.01,
    # ...and a laser's DN as the difference of two frames' means: the background's noise
    # twice, 2%.
    "frame_laser_dn_rel": 0.02,
    # -- centroid noise and the pair average (test_cycle_bound) -------------------------------
    # A pair's ideal range error against 1 / cosh(k dt / 2) - 1: the reflectors' depths
    # along the line of sight make the angles go as 1 / (range + depth), not 1 / range: 5%
    # at 5 m and beyond...
    "harmonic_pair_rel": 0.05,
    # ...and the truth plus the ideal error against the harmonic mean of the two ranges, in
    # metres (the same depths, at 20-60 m).
    "harmonic_range_m": 2e-4,
    # The per-cycle centroid noise an approach table reports (a few tens of cycles, each from
    # the spread of its spots) against the delta method (helpers.drawn_spot_centroid_error):
    # the linearisation and the sample's spread, within 20%.
    "drawn_centroid_noise_rel": 0.2,
    # pair_sigma against the spread of pair_average over 4,000 draws: a sample standard
    # deviation of 4,000 is known to 1 / sqrt(8000) = 1.1%; 5% is 4.5 of them.
    "pair_sigma_mc_rel": 0.05,
    # The Clopper-Pearson bound through scipy's iterative beta.ppf, fed back to binom.cdf.
    "clopper_pearson_rel": 1e-6,
    # -- corner cubes (test_cornercube, test_target_optics, test_cube_correction) --------------
    # A traced corner cube's one-pass retro fraction against Eckhardt's closed form,
    # absolute (test_cornercube, 100,000 rays per incidence through 1.3 R): Mitsuba's
    # ~1e-4 m spawn offsets bias a 1 cm cube by about +0.005, and the Monte Carlo error of
    # the fraction, 1.69 x sqrt(p (1 - p) / n), is at most 0.0027 (5 sigma 0.014).
    "cube_area_fraction": 0.02,
    # Eckhardt's (1971) table of the effective area, printed to 3 decimals (rounding 5e-4;
    # the closed form differs by at most 4.3e-4): 2e-3, while a degree of tilt moves the
    # area by ~0.03.
    "eckhardt_table_abs": 2e-3,
    # The six beams of a cube whose dihedral angles are all 90 deg + delta deviate by
    # 3.27 delta: the coefficient's three digits and second order in the offset.
    "dihedral_deviation_rel": 0.01,
    # The six deviations, equal by the cube's symmetry but for rounding: a millionth.
    "dihedral_symmetry_rel": 1e-6,
    # The lobe's returned power at 10 deg against the lens ray traced (50,000 rays each: a
    # 0.6% Monte Carlo error on the ratio): the thin-phase lobe ignores the lens's
    # astigmatism off axis (measured 3%); 5%.
    "lobe_vs_traced_rel": 0.05,
    # The shipped ILOAD's apparent depths (fitted k = 1.003 SRT, 0.994 LRT) against the depth
    # of the cubes as built: within 1%.
    "shipped_depth_rel": 0.01,
    # -- diffraction (test_diffraction, test_link_budget) --
    "airy_of_peak": 0.01,  # an FFT / no-lens far field vs the Airy pattern, of the peak
    "fft_peak_rel": 0.01,  # the FFT far field's on-axis peak vs 4 pi A^2 / lambda^2
    "parseval_rel": 1e-10,  # discrete Parseval: exact up to rounding
    "fft_pupil_area_rel": 0.02,  # a cube's sampled pupil area vs effective_area_fraction
    "fft_pupil_area_abs": 0.002,  # ... of the aperture, where the overlap is nearly gone
    # The Airy pattern (peak 1) at J1's zeros as tabulated to 9 decimals (A & S 9.5, delta
    # <= 5e-10): [2 J1(x) / x]^2 ~ (2 J0(x) delta / x)^2, ~1e-20 of the peak at most.
    "airy_zero_of_peak": 1e-18,
    # Born & Wolf's first bright ring, printed as 1.75% of the peak.
    "airy_ring_abs": 2e-4,
    # A binary disc 64 cells across (the cells whose centre is inside): its pixel area
    # against pi R^2, off by the boundary cells' balance, well inside 1%.
    "binary_disc_area_rel": 0.01,
    # -- the link budget (test_link_budget) --
    "fresnel_abs": 1e-12,  # two forms of Fresnel's equations
    "cube_face_direction_abs": 1e-12,  # face cosines vs the cube_to_world placement
    "log_slope_abs": 1e-3,  # range exponents of the limits
    "cross_section_rel": 0.01,  # a no-lens far-field peak vs sigma / (4 pi)
    "thin_lens_mc_rel": 0.03,  # the thin-lens ray trace (Monte Carlo) vs the link budget
    "thin_lens_paraxial_rel": 0.01,  # the thin-lens ray trace vs its exact paraxial form
    "thin_lens_tilted_rel": 0.025,  # the 3-D thin-lens trace at tilt vs the anisotropic form
    # The return's near and far asymptotes (E rho / 4, E rho / (D k)^2) 1e5 from the
    # transition range: off by D k or 4 / (D k), 2e-5.
    "asymptote_rel": 1e-4,
    # A lens design's worst spot at divergence_max, on the test's 7 x 37 tilt grid, against
    # min_electrons the design met on its own search (brentq to 1e-10).
    "design_electrons_rel": 1e-3,
    # -- rendered returns and lenses (test_return, test_target_optics) --
    # A rendered spot total (adaptive sampling to 1% render noise) against the closed form
    # or the link budget: the models' own approximations (the lobe for the lens, the
    # front-face Fresnel at tilt) are measured within 1.7%; 5% leaves them and 3 sigma of
    # render noise.
    "rendered_return_rel": 0.05,
    # The designed lens ray traced as built (200,000 rays) against the paraxial thin-lens
    # formulas (cone edge, returned power) and the sampled lobe ring by ring (~30,000 rays
    # a ring: 0.6% noise): the paraxial approximation's own error at 30 mrad, within 3%.
    "lens_paraxial_rel": 0.03,
    # The 808/850 ratio of a filtered cube's rendered return (2048 spp each) against the
    # filter's transmittance squared: the glass index change between the bands moves it by
    # a few percent.
    "filter_ratio_rel": 0.05,
    # A layer set's adaptively sampled spot (1% standard error) against a long reference, 3%
    # (plus 3 of the reference's own standard errors).
    "layer_spot_rel": 0.03,
    # -- rendering (test_render, test_target_plate, test_layers, test_earth) --------------------
    # A diffuse plate under a directional sun, rendered (Mitsuba, float32): rho E / pi, the
    # estimator exact (next-event estimation of a delta light), float32 rounds to ~1e-7;
    # 1e-3, as held.
    "sunlit_plate_rel": 1e-3,
    # a blurred spot's pixel fractions, rendered (about 18k rays on the disc) against a
    # Monte Carlo of 4e6 points: each fraction to 2% of the spot (3x the worst of 8 seeds),
    # its spread (second moment) to 5% (the worst of 8 seeds: 1.9%; the blur doubles it)
    "blurred_spot_fraction": 0.02,
    "blurred_spot_spread_rel": 0.05,
    # pixel_fraction with a Gaussian (3 x 3 Gauss-Hermite) against a Monte Carlo of the
    # lit disc, the defocus disc and the Gaussian (4e5 points: 8e-4 of the spot, 1 sigma):
    # the rule's own error is 1.3e-2 of the spot at worst (a 0.1 px spot on a pixel's
    # centre at 500 m), 2e-3 to 300 m
    "blurred_pixel_fraction": 0.02,
    # the black plate's sun rendered at 256 rays a pixel against its Lambertian closed form
    # (1.5% apart: the brightest pixel of ~100, each to ~1%)
    "neighbourhood_sun_rel": 0.05,
    # A plate lit by a 256-gon disc emitter 12 m away, 256 spp per pixel, against
    # rho L a^2 / (a^2 + R^2) (the 256-gon's area): Monte Carlo noise and the 3 cm off-axis
    # fall-off (< 1e-5); 1%.
    "disc_lit_plate_rel": 0.01,
    # Sunlit paint's 850/808 radiance ratio, means over a paint region, against the E490
    # irradiance and the material's reflectances: the render's noise; 1%.
    "band_ratio_rel": 0.01,
    # A plate lit by the Earth, 8192 spp over 64 pixels, against the quadrature: measured
    # within 0.1% (400 km) and 0.2% (two Earth radii up); 1%.
    "earth_render_rel": 0.01,
    # -- spectra (test_spectra) ----------------------------------------------------------------
    # Mitsuba's metal indices (its tables, from luxpop) against published normal reflectances.
    "metal_reflectance_abs": 0.005,
    # Sellmeier indices against the catalogues' 4-decimal values (Malitson, Schott).
    "glass_index_abs": 2e-4,
    # The E490 808/850 band ratio against the ~1.135 read off the table.
    "e490_ratio_abs": 0.01,
    # -- tilt and lens studies (test_tilt, test_lens, test_lens_board, test_calibrate, test_cli)
    # The solid cube's geometric limit in closed form with n rounded to 1.4525 against
    # cube_limits' (the Sellmeier index), degrees.
    "cube_limit_deg": 0.1,
    # The distortion study's fitted depth scale k at 3 m from two tilts: within 0.1 of 1.
    "distortion_scale_abs": 0.1,
    # An accuracy check, tighter than a wrong pose (avgsim.sim.truth.pose_wrong: 5% range or
    # 5 deg, the one definition of "wrong"): a Track pose against the truth (rendered or
    # drawn frames, in process or served), the bound (relative range, degrees).
    "track_range_rel": 0.01,
    "track_attitude_deg": 1.0,
    # A drawn service tracking a still target at 30 m: to a centimetre (test_serve).
    "drawn_track_range_m": 0.01,
    # The docking example's closing speed at 4 m against its braking law's: the PD loop on
    # noisy estimates, sampled at the end of the run; 15%.
    "docking_brake_rel": 0.15,
    # -- lens calibration (test_lens, test_lens_board), pixels --
    # The targets: a fitted lens vs the true one, median over the imager; a fitted
    # ILOAD's Az/El residual against the true lens, at worst over the imager.
    "lens_fit_median_px": 0.1,
    "lens_iload_max_px": 0.1,
    # A rendered disc's centroid, mean of 8 frames through the imager model: the
    # frame-to-frame sigma is ~0.005 px per axis (shot and read noise, render noise at
    # 256 rays per pixel), 0.002 px for the mean; the imager's fixed 1% PRNU adds a bias
    # of ~0.003 px. 0.01 px is over 3 combined sigma.
    "disc_centroid_px": 0.01,
    # A radiance image's centroid (no imager) at 1024 rays per pixel: render noise ~0.001.
    "radiance_centroid_px": 0.004,
    # disc_image_centroid (512-gon) against the closed form and the area quadrature.
    "disc_geometry_px": 1e-4,
    # The aligned ILOAD's centre against the true lens's (the boresight folded into eq 3).
    "lens_aligned_centre_px": 0.05,
    # OPENCV8's k1 alone, which its rational terms trade against k2-k6 at no cost in
    # projection: over campaign seeds 1-5 it comes out 3.4-4.4% low, a bias of the
    # parametrization, not noise; 10%.
    "opencv8_k1_rel": 0.1,
    # The unaligned ILOAD's boresight offset (median over the imager) against the fit's
    # frame rotation, one angle for the whole field; 20%.
    "unaligned_boresight_rel": 0.2,
    # The rendered dots' bias against the disc's image centroid: a regression slope of ~1.
    "perspective_slope_abs": 0.1,
    # The blur circle against the Gaussian thin lens: blur_radius_px's 0.5 D FL |1/z - 1/s| is
    # the thin lens's over s / (s - f), off by f / s = 7e-4 (f = 20 mm focused at 30 m).
    "blur_diameter_rel": 1e-3,
    # A 12-frame drawn-board lens fit's FL against the true 3643 px (test_cli)...
    "lens_fit_fl_rel": 1e-3,
    # ...and the calibration campaign's (8 frames), the 0.05% and 0.05 px of the
    # centre; each target's fitted depth scale k within 3% of the cubes as built.
    "campaign_fl_rel": 5e-4,
    "campaign_centre_px": 0.05,
    "campaign_depth_scale_abs": 0.03,
}


class posed:
    """A frame source bound to a truth, for tests that step the sensor by hand.

    ``posed(source, pose)(request)`` is ``source(request, pose(request.time))``, ``pose`` a
    trajectory or ``lambda time: (R, t)``; given a pose (``sim.host.fly`` passes one) it
    passes that. Everything else (``noise_draws``, ``rng``) is the source's, and
    ``reflector_pixels(time)`` is the source's at ``pose(time)``.
    """

    def __init__(self, source, pose):
        self.source, self.pose = source, pose

    def __call__(self, request, pose=None):
        return self.source(request, self.pose(request.time) if pose is None else pose)

    def reflector_pixels(self, time):
        return self.source.reflector_pixels(*self.pose(time))

    def __getattr__(self, name):
        return getattr(self.source, name)


def rotation_angle(R_a, R_b):
    """The angle of the rotation R_a^T R_b, radians in [0, pi]; (..., 3, 3) broadcasting.

    By scipy (the magnitude of the rotation vector, 2 atan2(|q_xyz|, |q_w|): accurate at
    every angle), not by avgsim.pipeline.attitude.rotation_angle, which tests compare to it.
    """
    from scipy.spatial.transform import Rotation

    M = np.einsum("...ji,...jk->...ik", np.asarray(R_a, float), np.asarray(R_b, float))
    shape = M.shape[:-2]
    return Rotation.from_matrix(M.reshape(-1, 3, 3)).magnitude().reshape(shape)


def matrix_from_eq21(q):
    """R_sensor_target of a seed 002 eq 21 quaternion (q1, q2, q3, q4), q4 the scalar, by
    scipy: eq 21's vector part is that of the target-from-sensor rotation (a roll of +a
    about X has q1 = -sin(a / 2)), so the matrix is scipy's (scalar-last) transposed."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, float)).as_matrix().swapaxes(-1, -2)


def drawn_spot_centroid_error(threshold_dn, *, total_dn=1500.0, sigma_px=1.2, noise_dn=1.0):
    """RMS random error and RMS bias, pixels per axis, of the centroid the flight pipeline
    measures on a SpotFrameSource spot (defaults: its spot), by the delta method.

    Pixel i's mean is mu_i = total x the Gaussian's integral over the pixel; fg - bg of two
    frames with noise_dn Gaussian noise, each rounded to integers (a rounding variance 1/12,
    dithered by the noise), is d_i ~ N(mu_i, s^2), s^2 = 2 (noise^2 + 1/12); a pixel is lit
    when the integer d_i > threshold, i.e. d_i > tau = floor(threshold) + 1/2. Its weight
    w_i = d_i [d_i > tau] has the truncated-normal moments E w = mu Q + s phi and
    E w^2 = (mu^2 + s^2) Q + s (mu + tau) phi (z = (tau - mu) / s, Q = 1 - Phi(z)), so the
    first moment x = sum x_i w_i / sum w_i has, linearised, variance
    sum (x_i - xbar)^2 var w_i / (sum E w_i)^2 and bias xbar - x_true (the threshold cuts
    the spot unevenly at most sub-pixel positions). Both are RMS over an 8 x 8 grid of
    sub-pixel positions (a moving target samples them all)."""
    s = math.sqrt(2.0 * (noise_dn**2 + 1.0 / 12.0))
    tau = math.floor(threshold_dn) + 0.5
    k = np.arange(-10, 11, dtype=float)  # pixel centres about the spot's pixel
    phase = (np.arange(8) + 0.5) / 8 - 0.5

    def pixel_integral(c):  # (phases, pixels) integral of the 1-D Gaussian over each pixel
        a = (k[None, :] - c[:, None]) / (sigma_px * math.sqrt(2.0))
        h = 0.5 / (sigma_px * math.sqrt(2.0))
        return 0.5 * (erf(a + h) - erf(a - h))

    gx, gy = pixel_integral(phase), pixel_integral(phase)
    mu = total_dn * gy[:, None, :, None] * gx[None, :, None, :]  # (py, px, rows, cols)
    z = (tau - mu) / s
    Q, phi = norm.sf(z), norm.pdf(z)
    Ew = mu * Q + s * phi
    var = (mu**2 + s**2) * Q + s * (mu + tau) * phi - Ew**2
    S = Ew.sum(axis=(-2, -1))
    noise2, bias2 = [], []
    for axis, c in ((-1, phase[None, :]), (-2, phase[:, None])):
        x = k.reshape((-1, 1) if axis == -2 else (1, -1))
        xbar = (Ew * x).sum(axis=(-2, -1)) / S
        noise2.append(((x - xbar[..., None, None]) ** 2 * var).sum(axis=(-2, -1)) / S**2)
        bias2.append((xbar - c) ** 2)
    return math.sqrt(np.mean(noise2)), math.sqrt(np.mean(bias2))


def pose_bound(target, R_sensor_target, t_sensor, sigma_rad, *, triples=None):
    """The Cramer-Rao bound (pipeline.pose.pose_crlb: the inverse Fisher information of the
    directions) of ``target``'s pose at the truth with centroid noise ``sigma_rad`` per
    axis, for the worst of ``triples`` (default: the target's flight triples; whichever the
    sensor solves with, its bound is no larger). Returns (sigma_range m, sigma_rotation rad).
    """
    from avgsim.pipeline.pose import pose_crlb

    triples = target.triples if triples is None else triples
    p = np.asarray(target.p_target, float)[np.array(triples)]
    b = pose_crlb(R_sensor_target, t_sensor, p, sigma_rad)
    return float(np.max(b.sigma_range)), float(np.max(b.sigma_rotation))


def assert_within_crlb(range_z, attitude_z):
    """Per-cycle and over-the-run checks of normalised pose errors (TOL["crlb_k"], the
    chi-square quantile): range_z = range error / sigma_range, attitude_z = angle /
    sigma_rotation, one entry per posed cycle (independent cycles: each Track pose is
    solved from its own pair of exposures)."""
    range_z, attitude_z = np.asarray(range_z, float), np.asarray(attitude_z, float)
    k = TOL["crlb_k"]
    assert np.all(np.abs(range_z) <= k), range_z
    assert np.all(attitude_z <= k), attitude_z
    limit = chi2.ppf(TOL["crlb_chi2_quantile"], range_z.size)
    assert np.sum(range_z**2) <= limit, (np.sum(range_z**2), limit)
    assert np.sum(attitude_z**2) <= limit, (np.sum(attitude_z**2), limit)


def difference(fg, bg):
    return np.maximum(fg.astype(np.int64) - bg.astype(np.int64), 0)


def roi_mask(shape, rois):
    mask = np.zeros(shape, bool)
    if rois is None:
        mask[:] = True
    else:
        for x0, y0, x1, y1 in rois:
            mask[y0 : y1 + 1, x0 : x1 + 1] = True
    return mask


def reference_segments(fg, bg, threshold, rois=None):
    """Runs of lit pixels per row from np.diff of the padded mask (a second algorithm)."""
    d = difference(fg, bg)
    lit = (d > threshold) & roi_mask(fg.shape, rois)
    padded = np.pad(lit, ((0, 0), (1, 1))).astype(np.int8)
    edges = np.diff(padded, axis=1)
    rows_s, cols_s = np.nonzero(edges == 1)
    _, cols_e = np.nonzero(edges == -1)
    out = np.empty(rows_s.size, SEGMENT_DTYPE)
    out["y"] = rows_s
    out["x_start"] = cols_s
    out["x_end"] = cols_e - 1
    csum = np.cumsum(np.pad(d * lit, ((0, 0), (1, 0))), axis=1)
    cxsum = np.cumsum(np.pad(d * lit * np.arange(fg.shape[1]), ((0, 0), (1, 0))), axis=1)
    out["sum_i"] = csum[rows_s, cols_e] - csum[rows_s, cols_s]
    out["sum_xi"] = cxsum[rows_s, cols_e] - cxsum[rows_s, cols_s]
    return out


def reference_spots(fg, bg, threshold, rois=None):
    """Spots from scipy.ndimage.label (8-connectivity) and sums over each label's pixels.

    Returns a dict keyed by (y_min, x_min, y_max, x_max, n) -> (sum_i, sum_xi, sum_yi).
    """
    d = difference(fg, bg)
    lit = (d > threshold) & roi_mask(fg.shape, rois)
    labels, n = ndimage.label(lit, structure=np.ones((3, 3)))
    if n == 0:
        return {}
    idx = np.arange(1, n + 1)
    yy, xx = np.indices(fg.shape)
    w = d * lit
    sum_i = ndimage.sum_labels(w, labels, idx)
    sum_xi = ndimage.sum_labels(w * xx, labels, idx)
    sum_yi = ndimage.sum_labels(w * yy, labels, idx)
    count = ndimage.sum_labels(lit, labels, idx)
    out = {}
    for k, sl in enumerate(ndimage.find_objects(labels)):
        key = (sl[0].start, sl[1].start, sl[0].stop - 1, sl[1].stop - 1, int(count[k]))
        assert key not in out
        out[key] = (int(sum_i[k]), int(sum_xi[k]), int(sum_yi[k]))
    return out


def spots_as_dict(spots):
    return {
        (int(s["y_min"]), int(s["x_min"]), int(s["y_max"]), int(s["x_max"]), int(s["n_pixels"])): (
            int(s["sum_i"]),
            int(s["sum_xi"]),
            int(s["sum_yi"]),
        )
        for s in spots
    }


# The OpenCV camera frame (x right, y down, z forward) from the sensor frame (x forward,
# y right, z down): p_cv = M_CV_SENSOR @ p_sensor.
M_CV_SENSOR = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def opencv_p3p(u, p_target, flags=None):
    """All P3P roots from cv2.solveP3P for unit sensor-frame directions u (3, 3).

    Returns a list of (R_sensor_target, t_sensor).
    """
    import cv2

    flags = cv2.SOLVEPNP_AP3P if flags is None else flags
    v = u @ M_CV_SENSOR.T
    image = (v[:, :2] / v[:, 2:]).reshape(3, 1, 2)
    _, rvecs, tvecs = cv2.solveP3P(
        np.ascontiguousarray(p_target, np.float64).reshape(3, 1, 3), image, np.eye(3), None, flags
    )
    out = []
    for r, t in zip(rvecs, tvecs, strict=True):
        R_cv = cv2.Rodrigues(r)[0]
        out.append((M_CV_SENSOR.T @ R_cv, M_CV_SENSOR.T @ t.ravel()))
    return out


def azel_of(R, t, p):
    """Exact azimuth/elevation (..., n, 2) of reflectors p (n, 3) at poses R, t."""
    from avgsim.pipeline import predict_azel

    az, el = predict_azel(R[..., None, :, :], t[..., None, :], p)
    return np.stack([az, el], axis=-1)


def spot_iload():
    """The logic tests' ILOAD (avgsim.pipeline.iload.spot_iload): the OE-like sensor with an
    OCT that suits SpotFrameSource's drawn spots (fixed totals and widths at every range)."""
    from avgsim.pipeline.iload import spot_iload as shipped

    return shipped()


def toml_literal(v):
    """TOML for parsed-TOML data (arrays and inline tables), written here, not by avgsim:
    the oracle the property tests feed the loaders with."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # 1.5, 1e-05, inf, -inf, nan are all TOML floats
    if isinstance(v, str):  # JSON's escapes are TOML's, but for DEL, which TOML escapes too
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(toml_literal(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_literal(k)} = {toml_literal(x)}" for k, x in v.items()) + "}"
    return v.isoformat()  # TOML dates and times


def toml_text(doc):
    """TOML text of a parsed document, every table inline (``[[panel]]`` as ``panel = [...]``)."""
    return "".join(f"{toml_literal(k)} = {toml_literal(v)}\n" for k, v in doc.items())


# -- steps several tests share ------------------------------------------------------------------


def assert_refused(read, error, cases):
    """``read(path)`` raises ``error`` matching ``match`` for each (path, content, match) of
    ``cases``, ``content`` written to ``path`` first (bytes; None leaves the path as it is)."""
    for path, content, match in cases:
        if content is not None:
            path.write_bytes(content)
        with pytest.raises(error, match=match):
            read(path)


def serve_until_signal(args, talk, stop):
    """``avgsim serve ARGS`` in a child process: ``talk(process)`` against it, then the signal
    ``stop`` and a wait (30 s) for the child to exit; it is killed whatever happens. Returns
    its exit code and standard error."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "avgsim", "serve", *args], stderr=subprocess.PIPE, text=True
    )
    try:
        talk(proc)
        proc.send_signal(stop)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    return proc.returncode, err


# -- property tests: hypothesis settings, and the messages' documented rules restated --------

#: The property tests of the pipeline's inputs (messages, ILOAD, the sensor).
PROPERTY = settings(max_examples=150, deadline=None)
#: The property tests of the text formats (configuration, trajectory): some take tmp_path, one
#: folder for every example.
FORMAT_SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

# The property tests of the messages (test_messages) and of the sensor (test_sensor) judge each
# outcome by these rules, the messages docstring's, not by the decoders themselves.

_B64 = "[A-Za-z0-9+/]"
#: Standard padded base64 as b64encode writes it: the unused low bits before '=' are zero.
BASE64 = re.compile(rf"(?:{_B64}{{4}})*(?:{_B64}[AQgw]==|{_B64}{{2}}[AEIMQUYcgkosw048]=)?")
#: Integers from here up round to infinity as a float64 (the largest double is 2^1024 - 2^971).
FLOAT_OVERFLOW = 2**1024 - 2**970
INTEGER_WIDTHS = {"u8": (0, 2**8), "u16": (0, 2**16), "u32": (0, 2**32), "i64": (-(2**63), 2**63)}


def is_integer(v):
    return isinstance(v, int) and not isinstance(v, bool)


def fits(kind, v):
    """Whether JSON value ``v`` is a valid field of encoding ``kind`` (messages docstring)."""
    if kind in INTEGER_WIDTHS:
        low, end = INTEGER_WIDTHS[kind]
        return is_integer(v) and low <= v < end
    if kind == "f64":
        return isinstance(v, float) or (is_integer(v) and abs(v) < FLOAT_OVERFLOW)
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str) and not any(0xD800 <= ord(c) <= 0xDFFF for c in v)
    if kind == "bytes":
        return isinstance(v, str) and BASE64.fullmatch(v) is not None
    k = int(kind[4:-1])
    return isinstance(v, list) and all(
        isinstance(row, list) and len(row) == k and all(fits("f64", x) for x in row) for row in v
    )


def field_kinds(cls):
    return {f.name: f.metadata["kind"] for f in dataclasses.fields(cls)}


def is_message(obj):
    """Whether the JSON object ``obj`` is a message: a known type, exactly its fields, each
    fitting its encoding."""
    if not isinstance(obj, dict):
        return False
    name = obj.get("type")
    cls = {c.__name__: c for c in msg.TYPES.values()}.get(name) if isinstance(name, str) else None
    if cls is None:
        return False
    kinds = field_kinds(cls)
    return set(obj) == {"type", *kinds} and all(fits(k, obj[n]) for n, k in kinds.items())


def sensor_state(sensor):
    """What a refused command must leave as it was."""
    return (
        sensor.mode,
        sensor.iload,
        sensor.staged,
        sensor.range_estimate,
        sensor.request(),
        sensor.time,
    )


# Strategies: JSON values, messages' JSON objects, mangled packets; nested values and mangled
# bytes for any format (test_iload's TOML values and binary images too).


def nested(scalars, *, key_size, table_size, max_leaves):
    """``scalars`` and lists (up to 4 entries) and tables (up to ``table_size`` keys of up to
    ``key_size`` characters) of them, nested: parsed JSON or TOML."""
    return st.recursive(
        scalars,
        lambda inner: (
            st.lists(inner, max_size=4)
            | st.dictionaries(st.text(max_size=key_size), inner, max_size=table_size)
        ),
        max_leaves=max_leaves,
    )


def mangle(draw, data, ops=("flip", "cut", "insert"), start=0):
    """Change bytearray ``data`` in place one to three times: at an offset from ``start`` on, a
    bit flipped, up to 9 bytes cut or 1 to 9 inserted (each op drawn from ``ops``)."""
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(ops))
        at = draw(st.integers(start, len(data)))
        if op == "flip" and at < len(data):
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del data[at : at + draw(st.integers(1, 9))]
        else:
            data[at:at] = draw(st.binary(min_size=1, max_size=9))


def at_path(doc, path):
    """The value at ``path`` (keys and indices) of parsed TOML or JSON ``doc``."""
    for k in path:
        doc = doc[k]
    return doc


JSON_EDGES = [-1, 0, 1, 255, 256, 2**16 - 1, 2**16, 2**32 - 1, 2**32, 2**63 - 1, 2**63, -(2**63)]
JSON_EDGES += [-(2**63) - 1, FLOAT_OVERFLOW - 1, FLOAT_OVERFLOW, 10**400]
json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.sampled_from(JSON_EDGES),
    st.floats(),
    st.text(max_size=12),
    st.binary(max_size=9).map(lambda b: base64.b64encode(b).decode()),
    st.binary(min_size=1, max_size=9).map(lambda b: base64.b64encode(b).decode()[:-1] + "A"),
    st.sampled_from(["QR==", "QUJD====", "QU JD", "!!!!", "\u00c4\u00c4\u00c4\u00c4", "\ud800"]),
)
json_values = nested(json_scalars, key_size=6, table_size=4, max_leaves=10)
json_numbers = st.floats() | st.integers(-(2**60), 2**60)


def valid_values(kind):
    """Values of ``kind`` that fit it."""
    if kind in INTEGER_WIDTHS:
        low, end = INTEGER_WIDTHS[kind]
        return st.integers(low, end - 1)
    if kind == "f64":
        return json_numbers
    if kind == "bool":
        return st.booleans()
    if kind == "str":
        return st.text(max_size=20)
    if kind == "bytes":
        return st.binary(max_size=40).map(lambda b: base64.b64encode(b).decode())
    k = int(kind[4:-1])
    return st.lists(st.lists(json_numbers, min_size=k, max_size=k), max_size=3)


MESSAGE_CLASSES = sorted(msg.TYPES.values(), key=lambda c: c.TYPE)
COMMAND_CLASSES = [c for c in MESSAGE_CLASSES if c.__name__.endswith("Command")]


@st.composite
def json_objects(draw, classes=MESSAGE_CLASSES):
    """A message's JSON object, each field either valid or any JSON value; sometimes a field
    missing, one too many, or the type itself mangled."""
    cls = draw(st.sampled_from(classes))
    obj = {"type": cls.__name__}
    for name, kind in field_kinds(cls).items():
        obj[name] = draw(st.one_of(valid_values(kind), valid_values(kind), json_values))
    change = draw(st.sampled_from(["none", "none", "none", "drop", "add", "type"]))
    if change == "drop" and len(obj) > 1:
        del obj[draw(st.sampled_from(sorted(set(obj) - {"type"})))]
    elif change == "add":
        obj[draw(st.text(max_size=8))] = draw(json_values)
    elif change == "type":
        obj["type"] = draw(json_values)
    return obj


@st.composite
def mangled_packets(draw):
    cls = draw(st.sampled_from(MESSAGE_CLASSES))
    m = cls(**{name: draw(valid_values(kind)) for name, kind in field_kinds(cls).items()})
    m = msg.from_json(msg.to_json(m))  # bytes from base64, arrays as arrays
    payload = bytearray(msg.encode(m)[7:-4])
    mangle(draw, payload)
    body = struct.pack("<BI", cls.TYPE, len(payload)) + payload
    return b"\xa5\x5a" + body + struct.pack("<I", zlib.crc32(body))
