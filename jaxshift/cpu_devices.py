"""Ask XLA for several host (CPU) devices, so independent networks can run on different cores.

XLA's CPU client exposes one device by default, and one device runs one program at a time. With
``--xla_force_host_platform_device_count=N`` it exposes N devices that share the machine's cores
and run their programs concurrently: the real-time ensemble (:mod:`jaxshift.realtime`) puts its
networks on different devices that way. The flag only takes effect before JAX creates its CPU
backend, which is why this module imports nothing from JAX.
"""

from __future__ import annotations

import os
import re
import sys

_FLAG = "--xla_force_host_platform_device_count"


def request_cpu_devices(count: int) -> bool:
    """Add ``--xla_force_host_platform_device_count=count`` to ``XLA_FLAGS`` unless it is set already.

    Returns True when the flag was added before JAX was imported (so it takes effect); False when
    JAX is imported already (too late to change) or XLA_FLAGS already sets a count (kept as it is).
    """
    if count < 1:
        raise ValueError(f"request_cpu_devices: count must be >= 1, got {count}")
    flags = os.environ.get("XLA_FLAGS", "")
    if re.search(rf"{_FLAG}=\d+", flags):
        return False
    if "jax" in sys.modules:
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={count}".strip()
    return True
