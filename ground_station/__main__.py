"""`python -m ground_station ...` is `auv-sil station ...`."""

import sys

from auv_sil_cli.cli import main

sys.exit(main(["station", *sys.argv[1:]]))
