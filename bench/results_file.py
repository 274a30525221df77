"""One way for the benches to write their rows: the command, the UTC date and the rows, whole
(a temp file renamed into place, so an interrupted bench leaves the previous file)."""

from __future__ import annotations

import json
import time

from proprioslam.atomic import atomic_write_text


def write_rows(path: str, script: str, args: list[str], rows: list[dict]) -> None:
    """Write ``rows`` to ``path`` with the command that made them (``script`` ``args``)."""
    doc = {
        "command": " ".join([script, *args]),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "runs": rows,
    }
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")
