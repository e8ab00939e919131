"""Class codes shared by the simulator, the classifier output and the evaluation tools."""

from __future__ import annotations

SOIL = 0
CROP = 1
WEED = 2
UNKNOWN = 3  # neither crop nor weed nor soil (withered foliage), or too uncertain to call
NO_LABEL = 255  # not observed / no ground truth

CLASS_NAMES = {SOIL: "soil", CROP: "crop", WEED: "weed", UNKNOWN: "unknown"}
CLASS_CODES = {name: code for code, name in CLASS_NAMES.items()}
# RViz colours (0xRRGGBB) for the classified cloud and the overlay image.
CLASS_COLOURS = {SOIL: 0x8B5A2B, CROP: 0x00C800, WEED: 0xFF0000, UNKNOWN: 0xFFFF00, NO_LABEL: 0x808080}
