"""The envelope table of docs/oct.md: per range of the shipped ILOAD's OCT, the laser
settings, the electrons per reflector the link budget gives at them (SRT and LRT, 15 deg
of tilt toward the laser side), and the threshold in electrons.

    .venv/bin/python scripts/envelope_table.py [ILOAD.toml]

Prints a Markdown table. The electrons are totals per reflector spot (the link budget's
`spot_electrons`); the threshold is converted with the imager's gain (DN per electron) for
comparison: a sub-pixel spot's peak pixel holds a part of its total (a half to a quarter,
by where it falls on the pixels), which the OCT's companion margin, measured on renders,
accounts for.
"""

import sys
from pathlib import Path

import numpy as np

from avgsim.calibration.link_budget import spot_electrons
from avgsim.optics import filter_transmittance
from avgsim.optics.camera import CameraModel
from avgsim.optics.imager import ImagerModel
from avgsim.pipeline.iload import Iload, default_iload
from avgsim.scenes import CornerCube, designed_cubes


def main(argv):
    il = Iload.from_toml(Path(argv[1]).read_text()) if len(argv) > 1 else default_iload()
    cam = CameraModel.pinhole(il.imager.fl)
    imager = ImagerModel(rows=il.rows, cols=il.cols)
    template = CornerCube(
        0.01, kind="solid_metal", metal="Al", window_transmittance=filter_transmittance(850.0)
    )
    srt = designed_cubes(il.srt, template)[0]
    lrt = designed_cubes(il.lrt, template)[0]
    tilt = np.radians(15.0)
    print(
        "| range (m) | searched | power (W) | exposure (ms) | SRT e- / reflector | "
        "LRT e- / reflector | threshold (DN) | threshold (e-) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in il.oct.range_m:
        s = il.settings(float(r))
        kw = dict(power=s.fg_power_w, exposure=s.exposure_s, band_nm=850.0, imager=imager)
        n_srt = float(spot_electrons(srt, cam, r, tilt, **kw))
        n_lrt = float(spot_electrons(lrt, cam, r, tilt, **kw))
        roles = "+".join(x.upper() for x in il.targets_to_search(float(r)))
        print(
            f"| {r:g} | {roles} | {s.fg_power_w:.3g} | {1e3 * s.exposure_s:.3g} | "
            f"{n_srt:.3g} | {n_lrt:.3g} | {s.threshold_dn:g} | "
            f"{s.threshold_dn / imager.gain:.0f} |"
        )


if __name__ == "__main__":
    main(sys.argv)
