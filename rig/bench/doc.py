"""Where the benchmarks put their figures: each benchmark owns one marked section of docs/BENCHMARKS.md and
rewrites only that, and every figure carries the machine it was measured on (build machines change from one
day to the next)."""
from __future__ import annotations

import os
import platform
from pathlib import Path

DOC_PATH = Path(__file__).resolve().parents[2] / "docs" / "BENCHMARKS.md"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_line() -> str:
    model = cpu_model()
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def write_section(start: str, end: str, lines: list[str], path: Path = DOC_PATH) -> Path:
    """Put one benchmark's section (between its `start` and `end` markers) into docs/BENCHMARKS.md, leaving
    every other section alone."""
    path.parent.mkdir(parents=True, exist_ok=True)
    block = "\n".join([start, *lines, end])
    text = path.read_text() if path.exists() else "# Benchmarks\n\nWritten by `rig bench NAME`; rerun to refresh.\n"
    if start in text and end in text:
        pre, rest = text.split(start, 1)
        text = pre + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(text)
    return path
