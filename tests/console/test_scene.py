"""The viser scene of the operator's 3D view (console/scene.py): each arm's colours, the
guides, a training attempt's targets and the phantom's band, held without a browser
(the page's side is tests/browser/test_operator_view.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest


def test_the_scene_colours_each_arm_and_tints_it_near_a_singularity():
    from server.console.scene import ALGORITHMIC, ARM_COLOUR, NEAR, Scene
    from server.control.limits import LimitConfig
    from server.control.model import chain_points, redundant_chain
    from server.signals import LOG_COLUMNS
    from tests.serve_util import free_port

    scene = Scene("127.0.0.1", free_port(), lambda: None, limits=LimitConfig)
    try:
        s = {c: 0.0 for c in LOG_COLUMNS} | {"q_u1": 1.2, "q_u2": 1.5, "q_l1": 1.57,
                                              "det_j_u": 0.0623, "det_j_l": 0.0}  # fmt: skip
        scene.draw(s)
        upper = scene.links[("u", 1)].color
        lower = scene.links[("l", 1)].color
        assert tuple(upper) == tuple(int(x) for x in ARM_COLOUR["u"])  # far: its own colour
        assert tuple(lower) == tuple(int(x) for x in ARM_COLOUR["l"])  # stretched, but idle
        scene.draw(s | {"cmd_l_x": 0.02})  # driven: its singularity now matters
        assert tuple(scene.links[("l", 1)].color) == tuple(int(x) for x in NEAR)  # red
        # the guides: each arm's reach circle, and joint 1's range at the shoulder
        get = scene.server.scene.get_handle_by_name
        pts = get("/shoulder_u/reach").points.reshape(-1, 3)
        assert [math.hypot(x, y) for x, y, _ in pts] == pytest.approx([0.2] * len(pts))  # l1+l2
        arc = get("/shoulder_l/q1_range").points  # from joint 1's lower limit to its upper
        lo, hi = (math.radians(d) for d in (LimitConfig().q1_min_deg, LimitConfig().q1_max_deg))
        r = math.hypot(*arc[0, 0, :2])
        assert arc[0, 0, :2] == pytest.approx((r * math.cos(lo), r * math.sin(lo)))
        assert arc[-1, 1, :2] == pytest.approx((r * math.cos(hi), r * math.sin(hi)))
        assert get("/shoulder_u").position[0] == pytest.approx(0.0)  # it follows the base
        scene.draw(s | {"x_b": 0.0005})
        assert "+0.500 mm" in scene.label.text
        assert not scene.links[("u", 3)].visible  # a 2-link arm: no third link drawn
        # a 3-link upper arm (SPEC §2.6): three links, purple at an algorithmic singularity
        s3 = s | {"q_u3": -0.6, "dq_u3": 0.0, "det_je_u": 1e-4, "sing_u": 0.0}
        scene.draw(s3)
        assert scene.links[("u", 3)].visible
        assert scene.links[("u", 3)].color == scene.links[("u", 1)].color
        scene.draw(s3 | {"sing_u": 2.0})
        assert tuple(scene.links[("u", 2)].color) == ALGORITHMIC
        pts = chain_points(redundant_chain(), (1.2, 1.5, -0.6))  # link 3: joint 3 → tip
        assert scene.links[("u", 3)].position[:2] == pytest.approx((pts[2] + pts[3]) / 2)
    finally:
        scene.close()


def test_the_scene_draws_a_training_attempts_targets_and_redraws_them_as_it_moves_on():
    from server.console.scene import TARGET_DONE, TARGET_LATER, TARGET_NOW, Scene
    from server.signals import LOG_COLUMNS
    from tests.serve_util import free_port

    targets = [{"x": 0.08, "y": 0.15, "r": 0.012, "arm": "u"},
               {"x": -0.08, "y": 0.15, "r": 0.012, "arm": "l"},
               {"x": 0.0, "y": 0.12, "r": 0.01, "arm": "u"}]  # fmt: skip
    drawn = {"now": {"targets": targets, "now": [1], "reached": 1}}
    scene = Scene("127.0.0.1", free_port(), lambda: None, targets=lambda: drawn["now"])
    try:
        s = {c: 0.0 for c in LOG_COLUMNS} | {"q_u1": 1.57, "q_l1": 1.57}
        scene.draw(s)
        get = scene.server.scene.get_handle_by_name
        colours = [tuple(get(f"/shoulder_{t['arm']}/target_{i}").colors.reshape(-1, 3)[0])
                   for i, t in enumerate(targets)]  # fmt: skip
        assert colours == [TARGET_DONE, TARGET_NOW, TARGET_LATER]
        ring = get("/shoulder_l/target_1").points.reshape(-1, 3)  # around its centre
        assert [math.hypot(x + 0.08, y - 0.15) for x, y, _ in ring] == pytest.approx(
            [0.012] * len(ring), abs=1e-7)  # (float32 points)  # fmt: skip
        drawn["now"] = {"targets": targets, "now": [2], "reached": 2}
        scene.draw(s)
        assert tuple(get("/shoulder_u/target_2").colors.reshape(-1, 3)[0]) == TARGET_NOW
        drawn["now"] = None  # the attempt ended: the targets go
        scene.draw(s)
        assert not scene._target_handles
    finally:
        scene.close()


def test_the_3d_view_draws_the_phantoms_band_at_its_tips_magnified():
    """SPEC §12: a translucent sphere at each phantom tip as wide as the band (drawn
    magnified as the deflection is), hidden with the phantom."""
    from server.console.scene import Scene
    from server.control.limits import LimitConfig
    from tests.serve_util import free_port

    scene = Scene("127.0.0.1", free_port(), lambda: None, limits=LimitConfig)
    try:
        p = {"x_b": 0.0, "q_u1": 1.2, "q_u2": 0.9, "q_l1": 1.57, "q_l2": 0.0,
             "band": {"tip_mm": 0.5, "x_b_mm": 0.01}}  # fmt: skip
        scene.draw_phantom(p)
        u = scene.band_spheres["u"]
        assert u.visible and u.scale == pytest.approx(0.5e-3 * scene.magnification)
        tip = scene.phantom_links[("u", 2)]  # (link 2 ends at the tip)
        assert math.hypot(*(np.array(u.position[:2]) - np.array(tip.position[:2]))) > 0.01
        scene.draw_phantom(p | {"band": {"tip_mm": None, "x_b_mm": None}})
        assert not u.visible  # (no band yet: none drawn)
        scene.draw_phantom(None)
        assert not scene.band_spheres["l"].visible and not scene.phantom_base.visible
    finally:
        scene.close()


def test_the_scene_draws_only_while_someone_watches_and_keeps_the_trail_meanwhile():
    import time
    from types import SimpleNamespace

    import msgspec
    import viser
    from viser._messages import ViewerCameraMessage
    from websockets.sync.client import connect

    from server.console.scene import LAYER, Scene
    from server.control.model import chain_points
    from server.signals import LOG_COLUMNS
    from tests.serve_util import free_port

    s = {c: 0.0 for c in LOG_COLUMNS} | {"q_u1": 1.2, "q_u2": 1.5, "q_l1": 1.57}
    msg = SimpleNamespace(state=s, predicted=None)
    port = free_port()
    scene = Scene("127.0.0.1", port, lambda: msg, rate_hz=50.0)
    try:
        t_end = time.monotonic() + 10
        while len(scene.trails["u"]) < 5:  # followed at the scene's rate, not drawn
            assert time.monotonic() < t_end
            time.sleep(0.02)
        assert scene.frames == 0
        first = scene.trails["u"][-1]  # the upper arm's tip, on its layer
        tip = chain_points(scene.chains["u"], (1.2, 1.5))[-1]
        assert np.allclose(first, (tip[0], tip[1], LAYER["u"]))
        ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"])
        try:  # (viser counts a viewer from its first camera message, as its page sends)
            origin, up = (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)
            camera = ViewerCameraMessage((1, 0, 0, 0), up, 1.0, 0.01, 10.0, 480, 640, origin, up)
            ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
            while scene.frames < 3:  # someone watches: drawn
                assert time.monotonic() < t_end
                time.sleep(0.02)
            # the trail it kept meanwhile goes on from the tip the drawing puts there
            assert len(scene.trails["u"]) > 5
            assert np.allclose(scene.trails["u"][-1], first, atol=1e-12)
        finally:
            ws.close()
        n = scene.frames
        t_end = time.monotonic() + 10
        while scene.server.get_clients():
            assert time.monotonic() < t_end
            time.sleep(0.02)
        time.sleep(0.2)
        assert scene.frames <= n + 1  # gone: no more drawing
    finally:
        scene.close()
