"""The imager's compiled per-pixel kernels (``ImagerModel``), apart so that importing the
imager, and the sensor description with it, does not import numba."""

import numba
import numpy as np

from avgsim.optics._random import seed_state, xoshiro_step, ziggurat_fast, ziggurat_slow

__all__ = ["digitise", "expose", "seed_state"]


@numba.njit(cache=True, nogil=True)
def expose(e, prnu, hot, dark, exposure, read_noise, dsnu, shot_scale, state, out):
    """Electrons of each pixel: signal x PRNU, dark current, hot pixels, then shot and read
    noise as one Gaussian of variance ``shot_scale * mean + read_noise^2``, then DSNU.

    The generator state lives in locals (see _random.xoshiro_step); the ziggurat's rare
    slow path goes through the state array.
    """
    rn2 = read_noise * read_noise
    s0, s1, s2, s3 = state[0], state[1], state[2], state[3]
    for i in range(e.shape[0]):
        for j in range(e.shape[1]):
            mean = e[i, j] * prnu[i, j] + dark + hot[i, j] * exposure
            while True:
                w, s0, s1, s2, s3 = xoshiro_step(s0, s1, s2, s3)
                z, ok = ziggurat_fast(w)
                if ok:
                    break
                state[0], state[1], state[2], state[3] = s0, s1, s2, s3
                z = ziggurat_slow(state, w)
                s0, s1, s2, s3 = state[0], state[1], state[2], state[3]
                if z == z:
                    break
            out[i, j] = mean + np.sqrt(shot_scale * mean + rn2) * z + dsnu[i, j]
    state[0], state[1], state[2], state[3] = s0, s1, s2, s3


@numba.njit(cache=True, nogil=True)
def digitise(electrons, full_well, gain, offset, out):
    """Full-well clip, gain, offset, rounding and 8-bit saturation."""
    for i in range(electrons.shape[0]):
        for j in range(electrons.shape[1]):
            x = min(max(electrons[i, j], 0.0), full_well) * gain + offset + 0.5
            out[i, j] = np.uint8(min(max(x, 0.0), 255.0))
