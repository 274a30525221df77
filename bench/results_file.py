"""One way for the benches to write their rows: the command, the UTC date, the machine, the
commit the code was at, and the rows, whole (a temp file renamed into place, so an interrupted
bench leaves the previous file)."""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

from proprioslam.atomic import atomic_write_text


def logs_parser(doc: str, json_help: str = "also write the rows here") -> argparse.ArgumentParser:
    """The command line of a bench over run logs: ``LOG.mcap [LOG.mcap ...] [--json OUT]``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--json", help=json_help)
    return ap


def write_rows(path: str, script: str, args: list[str], rows: list[dict]) -> None:
    """Write ``rows`` to ``path`` with the command that made them (``script`` ``args``)."""
    doc = {
        "command": " ".join([script, *args]),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
        },
        "commit": _commit(),
        "runs": rows,
    }
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")


def _commit() -> str | None:
    """The checkout's commit, with "+dirty" when code differs from it (None outside git)."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            # results files being rewritten (this bench's, another's) do not change the code
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!bench/results"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+dirty" if dirty else "")
