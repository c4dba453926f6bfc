"""The BVH check (core/motion/bvh.py) on small hand-written files: the header's facts worked
out by hand, and each kind of damage named with its line."""

import pytest

from swordblock_addon.core.errors import SwordBlockError
from swordblock_addon.core.motion.bvh import read_bvh_header

SMALL = """HIERARCHY
ROOT hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 40 10
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
1 2 3 0 0 0 0 0 0
1 2 3 0 0 0 0 5 0
1 2 3 0 0 0 0 9 0
"""


def header_of(tmp_path, text):
    path = tmp_path / "clip.bvh"
    path.write_text(text)
    return read_bvh_header(str(path))


def test_header_facts_by_hand(tmp_path):
    h = header_of(tmp_path, SMALL)
    assert h.joints == ("hips", "spine")
    # rest points: hips (0, 90, 0), spine (0, 140, 0), end (0, 180, 10): y spans 90
    assert h.extent == pytest.approx(90.0)
    assert h.scale == 0.01                       # 90 units: centimetres
    assert (h.frames, h.frame_time) == (3, pytest.approx(0.0333333))
    assert h.root_offset == (0.0, 90.0, 0.0) and h.root_start == (1.0, 2.0, 3.0)
    assert h.root_relative       # positions near 0 beside a 90 cm OFFSET: offsets, not places


@pytest.mark.parametrize("old, new, message", [
    ("  JOINT spine", "  JOINT spine\n  garbage here", r"line 7: expected \{ here, not 'garb"),
    ("    End Site", "    garbage here\n    End Site", r"line 10: unexpected 'garbage'"),
    ("    End Site", "    End Sight", r"line 10: 'End' without 'Site'"),
    ("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 2 Zrotation Xrotation",
     r"line 9: 2 rotation channels"),
    ("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation Xrotation",
     r"line 9: a channel is listed twice"),
    ("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation", r"line 9: CHANNELS 4 lists 3 channels"),
    ("CHANNELS 3 Zrotation Xrotation", "CHANNELS 3 Zrotation Wrotation",
     r"line 9: unknown channel 'Wrotation'"),
    ("OFFSET 0 50 0", "OFFSET 0 50", r"line 8: OFFSET needs 3 finite numbers"),
    ("OFFSET 0 50 0", "OFFSET 0 nan 0", r"line 8: OFFSET needs 3 finite numbers"),
    ("1 2 3 0 0 0 0 5 0", "1 2 3 0 0 0 0 five 0", r"line 20: a frame line needs 9 finite"),
    ("}\nMOTION", "}\nJOINT extra\n{\n}\nMOTION", r"JOINT outside ROOT"),
    ("}\nMOTION", "}\nROOT again\n{\n}\nMOTION", r"a second ROOT"),
    ("Frames: 3", "Frames: three", r"MOTION needs 'Frames: N'"),
    ("Frame Time: 0.0333333", "Frame Time: -1", r"frame time -1"),
])
def test_damage_is_named_with_its_line(tmp_path, old, new, message):
    assert old in SMALL
    with pytest.raises(SwordBlockError, match=message):
        header_of(tmp_path, SMALL.replace(old, new, 1))
