"""`python -m auv_sil_cli ...` is `auv-sil ...`."""

import sys

from auv_sil_cli.cli import main

sys.exit(main())
