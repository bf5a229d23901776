"""The process's own figures in Prometheus' standard names (Linux /proc; elsewhere none).

`process_resident_memory_bytes` (RSS [bytes]) and `process_cpu_seconds_total` (user +
system CPU time [s]), what `pliant load` and `pliant fuzz` scrape to plot a server's
memory and CPU over a run.
"""

from __future__ import annotations

import os
import resource
from pathlib import Path


def rss_bytes(stat: Path = Path("/proc/self/statm")) -> int | None:
    """Resident set size [bytes], or None where /proc is not there."""
    try:
        pages = int(stat.read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE")


def cpu_seconds() -> float:
    """User plus system CPU time of this process so far [s]."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def process_metrics() -> str:
    """The text format lines (newline-terminated)."""
    out = [
        "# HELP process_cpu_seconds_total Total user and system CPU time spent in seconds.",
        "# TYPE process_cpu_seconds_total counter",
        f"process_cpu_seconds_total {cpu_seconds():.6f}",
    ]
    rss = rss_bytes()
    if rss is not None:
        out += [
            "# HELP process_resident_memory_bytes Resident memory size in bytes.",
            "# TYPE process_resident_memory_bytes gauge",
            f"process_resident_memory_bytes {rss}",
        ]
    return "\n".join(out) + "\n"
