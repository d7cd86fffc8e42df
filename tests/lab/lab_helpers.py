"""Helpers of the laboratory tests."""

from __future__ import annotations

#: biaxial specimen 30 mm x 60 mm of d = 2.5 mm disks: about 290 disks
BIAXIAL_SAMPLE = ["sample.width=0.03", "sample.height=0.06", "sample.base_diameter=0.0025",
                  "prep.target_porosity=0.21"]
#: a small CBR mould 60 mm x 46 mm of d = 3 mm disks: about 300 disks
CBR_SAMPLE = ["sample.geometry=cbr", "sample.width=0.06", "sample.height=0.046",
              "sample.base_diameter=0.003", "prep.target_porosity=0.21"]



def sets(pairs) -> list[str]:
    """``--set`` arguments of ``KEY=VALUE`` strings."""
    return [a for kv in pairs for a in ("--set", kv)]
