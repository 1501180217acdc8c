"""`python -m vehicle_sim ...` is `auv-sil sim ...`."""

import sys

from auv_sil.cli import main

sys.exit(main(["sim", *sys.argv[1:]]))
