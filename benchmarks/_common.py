"""Small helpers shared by the benchmark scripts: where the figures came from."""

from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (the platform's processor string elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def usable_cpus() -> int:
    """What ``nproc`` prints: the CPUs this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def machine_line(*extra: str) -> str:
    """One line: CPUs, model, Python, ``extra`` (library versions), and the 1-minute load
    average, since a busy machine explains slow figures."""
    parts = [f"{usable_cpus()} CPUs", cpu_model(), f"Python {platform.python_version()}", *extra]
    if hasattr(os, "getloadavg"):
        parts.append(f"load {os.getloadavg()[0]:.2f}")
    return "machine: " + ", ".join(parts)
