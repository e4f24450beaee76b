"""The host: the GN&C computer's side of the command link, and the one loop that flies a
sensor against a frame source and a truth."""

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["HostModel"]


@dataclass(frozen=True)
class HostModel:
    """The GN&C host's side of the command link during an approach.

    Seed 002's sensor, once in Acquisition, keeps the range it was given (or, after a loss
    in Track, the last confident range) until the host sends another. A host that sees
    ``reacquire_after_cycles`` consecutive Acquisition cycles without a target re-sends an
    Acquisition command with its own navigation range: the true range times
    ``1 + range_error * N(0, 1)`` (clipped at 3 sigma), drawn from ``seed``. 0 cycles:
    the host never re-sends (the sensor alone).
    """

    reacquire_after_cycles: int = 10
    range_error: float = 0.05
    seed: int = 0

    def __post_init__(self):
        if int(self.reacquire_after_cycles) != self.reacquire_after_cycles or (
            self.reacquire_after_cycles < 0
        ):
            raise ValueError(
                f"HostModel(): reacquire_after_cycles is {self.reacquire_after_cycles!r}; "
                f"expected an integer >= 0"
            )
        if not (math.isfinite(self.range_error) and 0 <= self.range_error < 0.25 / 3):
            raise ValueError(
                f"HostModel(): range_error is {self.range_error!r}; expected 0 <= it < 1/12 "
                f"(3 sigma inside seed 002's 25% range gate)"
            )

    def rng(self):
        return np.random.default_rng(self.seed)

    def estimate(self, true_range, rng):
        """The host's navigation range for an Acquisition command, metres."""
        z = float(np.clip(rng.standard_normal(), -3.0, 3.0))
        return float(true_range) * (1.0 + self.range_error * z)
