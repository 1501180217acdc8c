"""`python -m auv_sil ...` is `auv-sil ...`."""

import sys

from auv_sil.cli import main

sys.exit(main())
