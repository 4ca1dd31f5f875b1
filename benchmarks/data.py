"""Where the benchmarks find the shared data: ``$OPTCTL_DATA``, else ``../shared/data``."""

from __future__ import annotations

import os
from pathlib import Path

DATA = Path(os.environ.get("OPTCTL_DATA",
                           Path(__file__).resolve().parent.parent.parent / "shared" / "data"))
