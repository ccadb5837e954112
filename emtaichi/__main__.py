"""``python -m emtaichi`` is the ``emtaichi`` command."""

import sys

from emtaichi.cli import main

sys.exit(main())
