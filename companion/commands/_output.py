"""How every command prints its result: JSON on stdout with ``--json``, else its text report."""

from __future__ import annotations

import json
import sys
from typing import Any, Callable


def emit(result: Any, as_json: bool, report: Callable[[Any], str], default: Callable[[Any], Any] | None = None) -> None:
    """Print ``result`` as indented JSON (``default`` converts what json cannot) or ``report(result)``."""
    if as_json:
        json.dump(result, sys.stdout, indent=2, default=default)
        sys.stdout.write("\n")
    else:
        print(report(result))
