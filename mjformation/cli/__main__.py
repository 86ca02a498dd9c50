"""``python -m mjformation.cli ...`` runs the command line."""

import sys

from mjformation.cli.main import main

sys.exit(main())
