"""Machine facts for reports and benchmarks."""

from __future__ import annotations

import platform


def cpu_model() -> str:
    """Return the processor name (Linux: /proc/cpuinfo), else the platform's."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
