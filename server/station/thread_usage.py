"""What the calling thread used, from the kernel: CPU time, context switches, page faults.

The control loop samples this around every tick's work so that a slow tick says *why* it was
slow: ``wall - cpu`` is time the thread was not running. With no context switch in that window
the thread was never descheduled by this kernel, so the time went to the hypervisor (a stolen
vCPU) or the host; voluntary switches mean it blocked (a lock, the GIL, I/O); involuntary ones
mean this kernel ran something else on its CPU; page faults are counted in the CPU time.

``getrusage(RUSAGE_THREAD)`` is Linux-only and costs well under a microsecond; elsewhere only
the CPU time (``time.thread_time``) is known and the counters stay at zero.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass

_RUSAGE_THREAD = getattr(resource, "RUSAGE_THREAD", None)


@dataclass(frozen=True)
class ThreadUsage:
    cpu_s: float
    voluntary_switches: int = 0
    involuntary_switches: int = 0
    page_faults: int = 0  # minor + major

    def __sub__(self, earlier: ThreadUsage) -> ThreadUsage:
        return ThreadUsage(
            self.cpu_s - earlier.cpu_s,
            self.voluntary_switches - earlier.voluntary_switches,
            self.involuntary_switches - earlier.involuntary_switches,
            self.page_faults - earlier.page_faults,
        )


ZERO_USAGE = ThreadUsage(0.0)


def thread_usage() -> ThreadUsage:
    """The calling thread's usage so far."""
    if _RUSAGE_THREAD is None:
        return ThreadUsage(time.thread_time())
    usage = resource.getrusage(_RUSAGE_THREAD)
    return ThreadUsage(
        # thread_time() is the precise total; getrusage's user/system split is tick-sampled
        time.thread_time(),
        usage.ru_nvcsw,
        usage.ru_nivcsw,
        usage.ru_minflt + usage.ru_majflt,
    )
