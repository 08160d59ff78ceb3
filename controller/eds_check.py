"""The EDS files a configuration names, read as canopen reads them, before any frame.

Why: `sra-controller run` hands each EDS to canopen only when it builds its remote nodes;
a garbage or truncated file then surfaced as "cannot open the bus" (exit 5) or a boot
failure after the boot time-out (exit 3). Reading every file once at load, with canopen's
own EDS import, and requiring the objects CiA 301 makes mandatory for every device, turns
that into bad input (exit 2) naming the file and the problem.

Mandatory (CiA 301): 0x1000 device type, 0x1001 error register, 0x1018 identity with at
least sub-index 1 (vendor id) — the boot compares it with the node's `vendor_id`.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

#: (index, sub-index or None for the object itself, what it is) that every EDS must define.
MANDATORY_OBJECTS: tuple[tuple[int, int | None, str], ...] = (
    (0x1000, None, "device type"),
    (0x1001, None, "error register"),
    (0x1018, None, "identity object"),
    (0x1018, 1, "identity vendor id"),
)


def eds_problem(path: Path) -> str | None:
    """What is wrong with the EDS at `path` (one line), or None if canopen reads it and it
    has every mandatory object. Cached per file version: a sweep reads each file once."""
    stat = path.stat()
    return _problem(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=64)
def _problem(path: str, _mtime_ns: int, _size: int) -> str | None:
    import canopen  # only for a configuration that names EDS files (not fk / ik)

    # canopen logs (and does not raise) for a missing [DeviceInfo]: the objects decide.
    eds_log = logging.getLogger("canopen.objectdictionary.eds")
    was_disabled, eds_log.disabled = eds_log.disabled, True
    try:
        od = canopen.import_od(path)
    except Exception as exc:  # canopen raises configparser, ValueError, ...
        lines = str(exc).strip().splitlines()
        return f"not an EDS canopen can read ({type(exc).__name__}: {lines[0] if lines else ''})"
    finally:
        eds_log.disabled = was_disabled
    missing = []
    for index, sub, what in MANDATORY_OBJECTS:
        if index not in od:
            if sub is None:
                missing.append(f"0x{index:04X} ({what})")
            continue
        if sub is not None:
            obj = od[index]
            if not hasattr(obj, "subindices") or sub not in obj.subindices:
                missing.append(f"0x{index:04X}:{sub} ({what})")
    if missing:
        return f"lacks the mandatory CiA 301 object(s) {', '.join(missing)}"
    return None
