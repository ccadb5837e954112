"""``python -m emtaichi`` is the ``emtaichi`` command."""

import sys

from emtaichi.apps.cli import main

sys.exit(main())
