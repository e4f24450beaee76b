"""Target Matrices: the published DART targets, the OE-like layout, and validation."""

import numpy as np
import pytest

from avgsim.pipeline import Target, load_target, target_names
from helpers import TOL


def test_dart_targets_as_published():
    # Hintze et al., section III.A, in metres.
    lrt = load_target("dart_lrt").p_target
    np.testing.assert_array_equal(lrt, [[-0.1413, 0, 0], [0, 0, -0.3557], [0, 0, 0.3557]])
    srt = load_target("dart_srt").p_target
    np.testing.assert_array_equal(
        srt, [[0.307, 0, -0.5477], [0.3577, -0.0406, -0.5477], [0.3577, 0.0406, -0.5477]]
    )


@pytest.mark.parametrize(
    ("name", "D", "L", "H"),
    [
        # seed 000's terms from seed 002's numbers: L between the face reflectors, H the
        # post height, D = sqrt(H^2 + (L/2)^2) from post to each face reflector.
        ("dart_lrt", np.hypot(0.1413, 0.3557), 2 * 0.3557, 0.1413),
        ("dart_srt", np.hypot(0.3577 - 0.307, 0.0406), 2 * 0.0406, 0.3577 - 0.307),
    ],
)
def test_dart_targets_in_seed_000_terms(name, D, L, H):
    t = load_target(name)
    p = t.p_target
    post, a, b = p[0], p[1], p[2]
    assert t.poles() == (0,)
    # Two face reflectors equidistant from the post: the isosceles (D, D, L) target.
    assert np.linalg.norm(post - a) == pytest.approx(D, abs=TOL["roundoff_long"])
    assert np.linalg.norm(post - b) == pytest.approx(D, abs=TOL["roundoff_long"])
    # The post stands at the mid-point of the face reflectors, at right angles to their line.
    assert np.dot(post - 0.5 * (a + b), b - a) == pytest.approx(0.0, abs=TOL["roundoff"])
    np.testing.assert_allclose(t.bales_terms(), (D, L, H), atol=TOL["roundoff_long"])
    # ... and toward the sensor (-X).
    assert (post - 0.5 * (a + b))[0] < 0


def test_oe_like_layout_follows_seed_002():
    srt = load_target("oe_srt")
    lrt = load_target("oe_lrt")
    for t in (srt, lrt):
        assert t.n_reflectors == 4 and t.poles() == (3,)
        plane_x = t.p_target[:3, 0]
        assert np.ptp(plane_x) == 0  # reflectors 1-3 on a plane parallel to the YZ plane
    np.testing.assert_array_equal(srt.p_target[3], [0, 0, 0])  # target origin at SRT 4
    assert srt.p_target[3, 0] < srt.p_target[0, 0]  # SRT 4 on a pole toward -X
    assert lrt.p_target[3, 0] > lrt.p_target[0, 0]  # LRT 4 on a pole toward +X
    assert lrt.p_target[:, 1].max() < srt.p_target[:, 1].min()  # LRT left of the SRT (-Y)


def test_all_shipped_targets_load():
    assert set(target_names()) == {"dart_lrt", "dart_srt", "oe_srt", "oe_lrt"}
    for name in target_names():
        t = load_target(name)
        assert not t.p_target.flags.writeable
        assert t.reflector_diameter > 0


@pytest.mark.parametrize(
    ("p", "kwargs", "match"),
    [
        ([[0, 0, 0], [0, 1, 0]], {}, r"expected \(n, 3\) with 3 <= n <= 16"),
        ([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]], {}, "collinear"),
        ([[0, 0, 0], [0, 1, 0], [0, 0, 1e-5]], {}, "coincide"),
        ([[0, 0, 0], [0, 1, 0], [0, 0, np.nan]], {}, "NaN"),
        ([[0, 0, 0], [0, 1, 0], [0, 0, 1]], {"roles": ("plane", "post", "plane")}, "roles"),
        ([[0, 0, 0], [0, 1, 0], [0, 0, 1]], {"names": ("a", "a", "b")}, "distinct labels"),
        ([[0, 0, 0], [0, 1, 0], [0, 0, 1]], {"reflector_diameter": 0.0}, "reflector_diameter"),
    ],
)
def test_bad_targets_are_rejected(p, kwargs, match):
    with pytest.raises(ValueError, match=match):
        Target("bad", p, **kwargs)


def test_unknown_target_and_reflector():
    with pytest.raises(KeyError, match="shipped targets are"):
        load_target("nope")
    with pytest.raises(KeyError, match="no reflector 'X'"):
        load_target("oe_srt").index("X")
    assert load_target("oe_srt").index("SRT4") == 3


def test_project_puts_a_reflector_on_the_boresight_at_the_principal_point():
    from avgsim.pipeline.iload import default_iload

    il = default_iload()
    target = il.lrt
    k = 2
    # the target placed so that reflector k sits on the sensor's +X axis, 25 m out
    t = np.array([25.0, 0.0, 0.0]) - target.p_target[k]
    x, y = target.project(np.eye(3), t, il.imager)
    assert x[k] == pytest.approx(il.imager.x0, abs=TOL["roundoff_amplified"])
    assert y[k] == pytest.approx(il.imager.y0, abs=TOL["roundoff_amplified"])
    # batched poses give what one pose at a time gives
    R = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])])
    ts = np.stack([t, t + [5.0, 0.1, -0.2]])
    xb, yb = target.project(R, ts, il.imager)
    for j in range(2):
        xj, yj = target.project(R[j], ts[j], il.imager)
        np.testing.assert_allclose(xb[j], xj)
        np.testing.assert_allclose(yb[j], yj)
