"""`python -m crwm.server`: the same as `crwm-serve`."""

from __future__ import annotations

import sys

from crwm.server import main

sys.exit(main())
