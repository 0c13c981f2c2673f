"""``python -m geomono`` runs the command line."""

import sys

from geomono.cli import main

sys.exit(main())
