"""What every benchmark here does with its result: name the commit, print the table, append it to --out."""

from __future__ import annotations

import subprocess


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        out = ""
    return out or "unknown"


def finish_report(lines: list[str], out: str | None) -> None:
    """Print the Markdown table and, with ``out``, append it to that file (e.g. experiments/RESULTS.md)."""
    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        with open(out, "a") as f:
            f.write(text + "\n")
