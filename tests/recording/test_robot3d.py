"""The Foxglove scene of a recording (recording/robot3d.py), as its messages carry it."""

from __future__ import annotations

import math


def test_the_foxglove_scene_of_a_3_link_arm_has_three_link_frames_and_tells_the_kind():
    import struct

    from server.recording import robot3d
    from server.signals import ROW_COLUMNS

    s = {c: 0.0 for c in ROW_COLUMNS} | {"q_u1": 1.2, "q_u2": 0.4, "q_u3": -0.5, "sing_u": 0}
    tf = robot3d.transforms(s, 0).encode()  # (protobuf: the frame names stand in it as text)
    assert b"arm_u_link3" in tf and b"arm_l_link3" not in tf
    assert struct.pack("<d", math.sin(-0.25)) in tf  # joint 3's rotation
    two = {k: v for k, v in s.items() if k not in ("q_u3", "sing_u")}
    assert b"arm_u_link3" not in robot3d.transforms(two, 0).encode()
    purple = struct.pack("<d", robot3d.ALGORITHMIC[0])
    assert purple not in robot3d.scene(s, 0).encode()
    assert purple in robot3d.scene(s | {"sing_u": 2}, 0).encode()
