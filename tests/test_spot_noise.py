"""The render noise of each spot's centroid in an adaptive box (``render.adaptive``): per
spot, not over the box, against shifts and shares drawn with a known spread."""

import numpy as np

from avgsim.render.adaptive import _centroid_se


def _box(shape=(24, 40)):
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]]
    return ys, xs, np.stack([xs.ravel(), ys.ravel()], -1)


def test_each_spot_carries_its_own_centroid_noise_not_the_boxs():
    """Two spots 20 px apart in one box, drawn in 16 batches: spot A moved by shifts of
    0.05 px RMS, spot B fixed, their light shared with 30% noise between them. Each spot's
    standard error is its own shifts' (A: std / sqrt(16) as the floor's truncation reads
    it, the same as alone; B: ~0); the box's centroid reads the shares' noise times their
    separation, more than 30 times that."""
    rng = np.random.default_rng(3)
    ys, xs, xy = _box()
    n = 16
    shifts = rng.normal(0.0, 0.05, (n, 2))
    shares = 1.0 + rng.normal(0.0, 0.3, (n, 2))
    stack = []
    for b in range(n):
        a = np.exp(-((xs - 10 - shifts[b, 0]) ** 2 + (ys - 12 - shifts[b, 1]) ** 2) / 2.0)
        c = np.exp(-((xs - 30) ** 2 + (ys - 12) ** 2) / 2.0)
        stack.append((shares[b, 0] * a + shares[b, 1] * c).ravel())
    stack = np.asarray(stack)
    rows = _centroid_se(stack, xy)
    assert rows.shape == (2, 4)
    rows = rows[np.argsort(rows[:, 0])]
    np.testing.assert_allclose(rows[:, :2], [[10, 12], [30, 12]], atol=0.05)
    expect = np.std(shifts, axis=0, ddof=1) / np.sqrt(n)
    # the centroid over the pixels above the floor follows 0.85-0.95 of a shift (the
    # truncated wings): A's own batches, alone in the box, give the same to 1e-9
    alone = _centroid_se(stack * (xs.ravel() < 20), xy)
    np.testing.assert_allclose(rows[0, 2:], alone[0, 2:], rtol=1e-9)
    assert np.all((rows[0, 2:] > 0.8 * expect) & (rows[0, 2:] < expect))
    assert np.all(rows[1, 2:] < 1e-3 * expect)
    c = (stack @ xy) / stack.sum(axis=1)[:, None]
    box = np.std(c, axis=0, ddof=1)[0] / np.sqrt(n)
    assert box > 30 * expect[0]


def test_one_batch_or_a_dark_box_has_no_spots():
    _, _, xy = _box((4, 5))
    assert _centroid_se(np.ones((1, 20)), xy).shape == (0, 4)
    assert _centroid_se(np.zeros((8, 20)), xy).shape == (0, 4)
