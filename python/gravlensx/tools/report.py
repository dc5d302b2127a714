"""What every report shares: the machine it ran on, and tables as aligned
text (printed as cases finish) or Markdown (written at the end)."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path


def repository_file(relative: str) -> str:
    """A file of the repository (an example scene, a .blend), looked for from
    the current folder and from this package's folders up; ``relative`` as it
    is when neither has it."""
    here = Path(__file__).resolve()
    for folder in [Path.cwd(), *here.parents]:
        if (folder / relative).exists():
            return str(folder / relative)
    return relative


def machine() -> str:
    """CPU model, logical cores, OS and Python version, in one line."""
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    system = f"{platform.system()} {platform.release()}"
    return f"{cpu}, {os.cpu_count()} logical cores, {system}, Python {platform.python_version()}"


def provenance() -> dict[str, str]:
    """Where and when a scene's numbers were measured: machine, UTC date, commit."""
    try:
        head = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=10)
        commit = head.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    return {"machine": machine(), "date": time.strftime("%Y-%m-%d", time.gmtime()), "commit": commit}


def text_row(cells: Sequence[str], columns: Sequence[tuple[str, int]]) -> str:
    """One row of a fixed-width text table; ``columns`` are (title, width)."""
    return "  ".join(f"{c:<{w}}" for c, (_, w) in zip(cells, columns, strict=True))


def text_header(columns: Sequence[tuple[str, int]]) -> str:
    return text_row([name for name, _ in columns], columns)


def markdown_table(titles: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """Lines of a Markdown table."""
    lines = ["| " + " | ".join(titles) + " |", "|" + "---|" * len(titles)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines
