"""``python -m tng_studio`` is the ``tng-studio`` command."""

import sys

from tng_studio.cli import main

sys.exit(main())
