"""`python -m vehicle_sim ...` is `auv-sil sim ...`."""

import sys

from auv_sil_cli.cli import main

sys.exit(main(["sim", *sys.argv[1:]]))
