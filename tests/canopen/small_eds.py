"""Minimal EDS files written by a test: the mandatory objects plus the sections a case needs.

Each test states the few objects that reproduce its case (canopen's own sample.eds is not
copied into the repository); `write_eds` adds [FileInfo], [DeviceInfo] and 0x1000, 0x1001,
0x1018:0–1 so canopen parses the file without warnings.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

_HEADER = """\
[FileInfo]
FileName=small.eds
EDSVersion=4.0

[DeviceInfo]
VendorName=test
NrOfRXPDO=0
NrOfTXPDO=0

[1000]
ParameterName=Device type
ObjectType=0x7
DataType=0x0007
AccessType=ro
DefaultValue=0
PDOMapping=0

[1001]
ParameterName=Error register
ObjectType=0x7
DataType=0x0005
AccessType=ro
DefaultValue=0
PDOMapping=0

[1018]
ParameterName=Identity object
ObjectType=0x9
SubNumber=2

[1018sub0]
ParameterName=Highest sub-index supported
ObjectType=0x7
DataType=0x0005
AccessType=const
DefaultValue=1
PDOMapping=0

"""


def write_eds(tmp_path: Path, sections: str, *, identity: str | None = None) -> Path:
    """Write header + ``sections`` (dedented INI text) to ``tmp_path``/small.eds.

    ``identity`` replaces the default [1018sub1] (Vendor-ID, DefaultValue=0) section body.
    """
    vendor = identity or "ParameterName=Vendor-ID\nObjectType=0x7\nDataType=0x0007\n" \
        "AccessType=ro\nDefaultValue=0\nPDOMapping=0\n"
    text = _HEADER + "[1018sub1]\n" + textwrap.dedent(vendor) + "\n" + textwrap.dedent(sections)
    path = tmp_path / "small.eds"
    path.write_text(text)
    return path
