"""The rendering quality's defaults (``render_layers``, ``ApproachConfig``): a leaf with no
imports, so that a configuration can state them without loading the renderer."""

__all__ = ["SPOT_BATCH_SPP", "SPOT_REL_ERROR", "SPP"]

#: Rays per pixel away from the reflector spots.
SPP = 4
#: The relative standard error of each spot's total at which adaptive sampling stops.
SPOT_REL_ERROR = 0.03
#: Rays per pixel in each adaptive batch over a spot.
SPOT_BATCH_SPP = 64
