"""EDS loading for the emulation: canopen's parser, then the repairs it needs.

Everything that builds an emulated node's dictionary loads it here (`load_od`), so one
place knows where canopen's `import_od` and CiA 306 disagree:

* Compact sub-objects (``CompactSubObj=N`` on an ARRAY, CiA 306 §4.6.3.3): canopen (2.4)
  makes sub-index 0 an UNSIGNED8 with no value (so it reads 0) and the default access
  ``rw``, and adds sub-indices 2..N only if a ``[xxxxName]`` section names them. CiA 306
  defines sub-index 0 as UNSIGNED8, read-only, value N, and sub-indices 1..N all of the
  object's type, access and default. The loader sets sub 0 so and adds the missing
  sub-indices (named "<ParameterName><k>"). A ``[xxxxValue]`` section (per-sub values of a
  compact object) is not read: the sub-indices take the object's DefaultValue.

(ParameterValue over DefaultValue is the object store's business: hil/canopen/od.py.)
"""

from __future__ import annotations

import copy
import re
from configparser import RawConfigParser
from pathlib import Path

import canopen
from canopen.objectdictionary import ObjectDictionary, ODArray
from canopen.objectdictionary import datatypes as dt

__all__ = ["complete_compact_arrays", "load_od"]

_INDEX_SECTION = re.compile(r"^[0-9A-Fa-f]{4}$")


def load_od(eds: str | Path, node_id: int | None = None) -> ObjectDictionary:
    """canopen's dictionary of ``eds`` for ``node_id`` ($NODEID resolved), CiA 306-complete."""
    od = canopen.import_od(str(eds), node_id)
    complete_compact_arrays(od, _parse(Path(eds)))
    return od


def complete_compact_arrays(od: ObjectDictionary, eds: RawConfigParser) -> list[int]:
    """Make every ``CompactSubObj`` array of ``od`` what CiA 306 says (see the module
    docstring); return the indices repaired."""
    repaired = []
    for section in eds.sections():
        if not _INDEX_SECTION.match(section) or not eds.has_option(section, "CompactSubObj"):
            continue
        index = int(section, 16)
        array = od.get(index)
        if not isinstance(array, ODArray) or 1 not in array.subindices:
            continue
        count = int(eds.get(section, "CompactSubObj"), 0)
        if not 1 <= count <= 0xFE:
            continue  # not a valid compact object: left as canopen read it
        sub0 = array.subindices[0]
        sub0.data_type = dt.UNSIGNED8
        sub0.access_type = "ro"
        sub0.default = sub0.value = count
        template = array.subindices[1]
        for sub in range(2, count + 1):
            if sub not in array.subindices:
                member = copy.copy(template)
                member.subindex = sub
                member.name = f"{array.name}{sub}"
                array.add_member(member)
        repaired.append(index)
    return repaired


def _parse(path: Path) -> RawConfigParser:
    """The EDS as canopen reads it (';' comments, case-sensitive keys)."""
    eds = RawConfigParser(inline_comment_prefixes=(";",))
    eds.optionxform = str  # type: ignore[assignment, method-assign]
    with path.open() as fp:
        eds.read_file(fp)
    return eds
