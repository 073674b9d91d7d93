"""What every benchmark report records about how it was made: the command that wrote it, the git
commit it ran at and the date (UTC)."""

from __future__ import annotations

import datetime
import subprocess
import sys


def git_commit() -> str:
    """HEAD of the repository the benchmark runs in ("unknown" outside a git checkout)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def provenance(script: str, argv: list[str] | None = None) -> dict:
    """{"command": "python benchmarks/<script> <args>", "git_commit", "date"} for a report; `argv` the
    arguments the script parsed (default: the process's own)."""
    args = list(argv if argv is not None else sys.argv[1:])
    return {"command": " ".join(["python", f"benchmarks/{script}", *args]), "git_commit": git_commit(),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
