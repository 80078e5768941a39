"""Allow ``python -m cclik_drake.cli``."""

import sys

from cclik_drake.cli import main

sys.exit(main())
