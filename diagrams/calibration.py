"""Interactive calibration in simulation: a virtual user presses each highlighted
point of three segments; the fitted quads go to a calibration file.

    python3 diagrams/calibration.py [OUT_FILE]
"""

import sys

from drake_skin.cli import main

out = sys.argv[1] if len(sys.argv) > 1 else "out/calibration/layout.yaml"
sys.exit(main(["calibrate", "--sim", "--segments", "3,21,44", "--out", out]))
