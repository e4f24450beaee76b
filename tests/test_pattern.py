"""Pattern recognition on angle lists: true identification, refusals, ambiguity."""

import numpy as np
import pytest

from avgsim.pipeline import load_target
from avgsim.pipeline.pattern import pair_separation_bounds, recognise
from avgsim.pipeline.synthetic import random_poses
from helpers import assert_within_crlb, azel_of, pose_bound, rotation_angle

NOISE_RAD = 1.4e-5  # the angles' noise per axis


def scene(name, seed, n_clutter, range_m=(20.0, 120.0), noise=NOISE_RAD, max_roll=np.pi):
    t = load_target(name)
    R, tt = random_poses(
        1,
        range_m=range_m,
        max_tilt=np.radians(30),
        fov_half=np.radians(4),
        max_roll=max_roll,
        seed=seed,
    )
    rng = np.random.default_rng(seed)
    ae = azel_of(R, tt, t.p_target)[0] + rng.normal(0, noise, (t.n_reflectors, 2))
    clutter = rng.uniform(-0.12, 0.12, (n_clutter, 2))
    spots = np.vstack([ae, clutter])
    order = rng.permutation(len(spots))
    return t, R[0], tt[0], spots[order], np.argsort(order)[: t.n_reflectors]


@pytest.mark.parametrize(
    ("name", "n_clutter", "at_least"),
    # A three-reflector target has no check spot: clutter that happens to form a plausible
    # triangle makes it ambiguous, and it is refused, so it is found less often.
    [("oe_lrt", 16, 36), ("oe_srt", 16, 36), ("dart_lrt", 6, 20)],
)
def test_identifies_reflectors_among_clutter(name, n_clutter, at_least):
    rng_m = (2.0, 8.0) if name == "oe_srt" else (20.0, 120.0)
    dart = name.startswith("dart")
    found = 0
    range_z, attitude_z = [], []
    for seed in range(40):
        t, R, tt, spots, truth = scene(
            name,
            seed,
            n_clutter=n_clutter,
            range_m=rng_m,
            max_roll=np.radians(60) if dart else np.pi,
        )
        est = np.linalg.norm(tt) * np.random.default_rng(seed).uniform(0.85, 1.15)
        kwargs = {"triples": [(0, 1, 3)]} if name == "oe_srt" else {}
        if dart:
            kwargs["max_roll"] = np.radians(90)  # DART LRT is symmetric under a 180 deg roll
        rec = recognise(t, spots, np.full(len(spots), 10), range_estimate=est, **kwargs)
        if rec.found:
            found += 1
            np.testing.assert_array_equal(rec.spot_index, truth)  # never a wrong match
            # the pose against the Cramer-Rao bound of the triple it was solved from, at
            # the angles' noise (1.4e-5 rad per axis); measured: within 2.7 sigma
            sigma_range, sigma_rotation = pose_bound(t, R, tt, NOISE_RAD, triples=[rec.triple])
            range_z.append((np.linalg.norm(rec.t_sensor) - np.linalg.norm(tt)) / sigma_range)
            attitude_z.append(rotation_angle(rec.R_sensor_target, R) / sigma_rotation)
    assert found >= at_least  # the rest refused, never misidentified
    assert_within_crlb(range_z, attitude_z)


def test_refusals():
    t, _, tt, spots, truth = scene("oe_lrt", 3, n_clutter=5)
    r = np.linalg.norm(tt)
    sizes = np.full(len(spots), 10)
    assert recognise(t, spots, sizes, range_estimate=r).found
    assert recognise(t, spots, sizes, range_estimate=r / 1.3).reason  # 30% off
    assert not recognise(t, spots, sizes, range_estimate=r * 1.4).found
    small = sizes.copy()
    small[truth[0]] = 500  # one reflector's spot outside the size gate
    rec = recognise(t, spots, small, range_estimate=r, size_gate=(1, 100))
    assert not rec.found
    assert recognise(t, spots[truth[:3]], sizes[:3], range_estimate=r).reason == "no candidates"


def test_duplicate_patterns_are_refused_as_ambiguous():
    # Two copies of the same target side by side: either would fit; neither is reported.
    t = load_target("dart_lrt")
    R, tt = random_poses(1, range_m=(60, 61), max_tilt=0.1, fov_half=0.0, seed=4)
    a = azel_of(R, tt, t.p_target)[0]
    b = a + [0.01, 0.0]
    rec = recognise(
        t, np.vstack([a, b]), np.full(6, 10), range_estimate=60.0, max_roll=np.radians(90)
    )
    assert not rec.found and rec.reason == "ambiguous"


def test_separation_bounds_contain_every_pose():
    # Independent check: pairwise angles over random poses in the envelope lie in the bounds.
    t = load_target("oe_lrt")
    R, tt = random_poses(3000, range_m=(40.0, 60.0), max_tilt=np.radians(40), seed=5)
    ae = azel_of(R, tt, t.p_target)
    u = np.stack(
        [
            np.cos(ae[..., 1]) * np.cos(ae[..., 0]),
            np.cos(ae[..., 1]) * np.sin(ae[..., 0]),
            -np.sin(ae[..., 1]),
        ],
        -1,
    )
    lo, hi = pair_separation_bounds(t.p_target, 40.0, 60.0, np.radians(40))
    sep = np.arccos(np.clip(np.einsum("nid,njd->nij", u, u), -1, 1))
    off = ~np.eye(4, dtype=bool)
    assert np.all(sep[:, off] >= lo[off]) and np.all(sep[:, off] <= hi[off])
