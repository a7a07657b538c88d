"""A recording to an MP4 (SPEC §7): the robot from above as the operator's view shows
it, drawn by MuJoCo's offscreen renderer, and under it a strip of x_b and det J with a
time cursor, the state strip and the events as captions; H.264 by imageio-ffmpeg's own
ffmpeg.  All or nothing: written beside the target, moved in once complete."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw

from server.render.gl import RenderError, ensure_context_class
from server.render.source import Source

UPPER, LOWER = (0.20, 0.45, 0.85), (0.90, 0.50, 0.15)
NEAR = (0.85, 0.10, 0.10)
NEAR_FRAC = 0.1  # |det J| under this share of l1 l2: near a singularity (as the page)
TRAIL_S = 3.0
CAPTION_S = 3.0  # an event's caption stays this long
PHANTOM_RGBA = (0.2, 0.75, 0.45, 0.35)
BAND_RGBA = (0.39, 0.45, 0.55, 0.25)  # the phantom's band (SPEC §12)
PHANTOM_HOLD_S = 1.0  # a phantom older than this is no longer drawn
STATES = (
    ("deadman", "deadman"),
    ("sigma_u", "sigma -1"),
    ("latch_u", "latch"),
    ("stall_u", "stall"),
    ("limit_flags", "limit"),
    ("estop", "e-stop"),
)
MAX_SIDE = (3840, 2160)


@dataclass(frozen=True)
class Options:
    width: int = 1280
    height: int = 720
    fps: float = 30.0
    t_from: float = 0.0
    t_to: float | None = None
    speed: float = 1.0  # recording seconds per video second
    magnify: float = 20.0  # the base's deflection drawn this many times (the 3D view's)

    def check(self, duration: float) -> tuple[float, float]:
        w, h = self.width, self.height
        if not (160 <= w <= MAX_SIDE[0] and 120 <= h <= MAX_SIDE[1]) or w % 2 or h % 2:
            raise RenderError(f"--size {w}x{h}: even sides, 160x120 to {MAX_SIDE[0]}x{MAX_SIDE[1]}")
        if not (1.0 <= self.fps <= 120.0):
            raise RenderError(f"--fps {self.fps:g}: 1 to 120")
        if not (0.01 <= self.speed <= 100.0):
            raise RenderError(f"--speed {self.speed:g}: 0.01 to 100")
        if not (0.0 <= self.magnify <= 1000.0):
            raise RenderError(f"--magnify {self.magnify:g}: 0 to 1000")
        t1 = duration if self.t_to is None else self.t_to
        if self.t_from < 0 or self.t_from >= duration:
            raise RenderError(f"--from {self.t_from:g}: the recording lasts {duration:.2f} s")
        if t1 <= self.t_from or t1 > duration + 1e-9:
            raise RenderError(f"--to {t1:g}: after --from and within {duration:.2f} s")
        return self.t_from, t1


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise RenderError(f"--size {text}: WxH, e.g. 1280x720") from None
    return w, h


class Scene:
    """The MuJoCo view from above, the arms coloured, the bent beam and the tip trail."""

    def __init__(self, src: Source, width: int, height: int) -> None:
        import mujoco

        from server.plant.sim import DEFAULT_MODEL, REDUNDANT_MODEL

        self.mj = mujoco
        spec = mujoco.MjSpec.from_file(str(REDUNDANT_MODEL if src.links_u == 3 else DEFAULT_MODEL))
        spec.visual.global_.offwidth = max(width, 640)
        spec.visual.global_.offheight = max(height, 480)
        spec.visual.quality.offsamples = 0  # no multisampling: software GL pays it per pixel
        spec.worldbody.add_geom(
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[2, 2, 0.01],
            pos=[0, 0, -0.16],
            rgba=[0.95, 0.95, 0.93, 1],
        )
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        beam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "beam")
        m.geom_rgba[beam] = [0.6, 0.6, 0.4, 0.25]  # the straight beam: a ghost
        body_of = [m.body(int(b)).name for b in m.geom_bodyid]
        self.arms = {a: [i for i, n in enumerate(body_of) if n.startswith(f"{a}_")] for a in "ul"}
        ensure_context_class()
        try:
            self.renderer = mujoco.Renderer(m, height, width)
        except Exception as exc:
            raise RenderError(
                f"MuJoCo's renderer cannot start ({exc}); install Debian's libegl1 "
                "libgl1-mesa-dri, or libosmesa6 with MUJOCO_GL=osmesa"
            ) from None
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        # the arms' reach (0.2 m about the shoulder) and the beam's tip end in view
        self.cam.lookat[:] = [0.0, -0.02, 0.0]
        self.cam.elevation, self.cam.azimuth = -90.0, 90.0
        self.cam.distance = 0.16 + 0.27 / math.tan(math.radians(m.vis.global_.fovy / 2))
        self.src = src

    def _tint(self, arm: str, k: int) -> list[float]:
        det = abs(self.src.cols[f"det_j_{arm}"][k]) / 0.01  # l1 l2 = 0.01 m²
        base = UPPER if arm == "u" else LOWER
        s = max(0.0, 1.0 - det / NEAR_FRAC) if det < NEAR_FRAC else 0.0
        return [*(b + s * (n - b) for b, n in zip(base, NEAR, strict=True)), 1.0]

    def draw(self, k: int, magnify: float) -> NDArray[np.uint8]:
        mj, m, d, c = self.mj, self.model, self.data, self.src.cols
        xb = magnify * c["x_b"][k]
        d.qpos[0] = xb
        names = (
            ("u1", "u2", "u3", "l1", "l2") if self.src.links_u == 3 else ("u1", "u2", "l1", "l2")
        )
        d.qpos[1:] = [c[f"q_{j}"][k] for j in names]
        mj.mj_forward(m, d)
        for a in "ul":
            m.geom_rgba[self.arms[a]] = self._tint(a, k)
        r = self.renderer
        r.update_scene(d, self.cam)
        for f in (
            mj.mjtRndFlag.mjRND_SHADOW,
            mj.mjtRndFlag.mjRND_REFLECTION,
            mj.mjtRndFlag.mjRND_SKYBOX,
        ):
            r.scene.flags[f] = 0
        scn = r.scene
        self._add(
            scn,
            mj.mjtGeom.mjGEOM_CAPSULE,
            0.004,
            [0.0, -0.4, -0.1],
            [xb, 0.0, -0.1],
            [0.55, 0.55, 0.25, 1.0],
        )  # the beam, bent by the magnified deflection
        step = max(round(0.1 / self.src.dt), 1)
        k0 = max(k - round(TRAIL_S / self.src.dt), 0)
        self._phantom(scn, k * self.src.dt, magnify)
        for a, z, col in (("u", 0.05, UPPER), ("l", -0.05, LOWER)):
            for j in range(k0, k + 1, step):
                age = (k - j) / max(k - k0, 1)
                p = [c[f"ee_{a}_x"][j] + magnify * c["x_b"][j], c[f"ee_{a}_y"][j], z]
                self._add(scn, mj.mjtGeom.mjGEOM_SPHERE, 0.003, p, None, [*col, 0.9 - 0.7 * age])
        return r.render()

    def _phantom(self, scn, t: float, magnify: float) -> None:
        """The phantom the ground showed at t (through a link): translucent arms, and a
        translucent sphere at each tip as wide as its band (SPEC §12), magnified as the
        deflection is (at least 3 mm: seen where the band is nothing)."""
        ph = self.src.phantom
        if ph is None:
            return
        i = int(np.searchsorted(ph[:, 0], t, side="right")) - 1
        if i < 0 or t - ph[i, 0] > PHANTOM_HOLD_S:
            return
        x_b, qu1, ql1 = ph[i, 1], ph[i, 2], ph[i, 4]
        base = np.array([magnify * x_b, 0.0])
        for z, q1, tip in ((0.05, qu1, ph[i, 6:8]), (-0.05, ql1, ph[i, 8:10])):
            elbow = base + 0.1 * np.array([math.cos(q1), math.sin(q1)])
            end = base + tip  # (the tip as predicted: a 3-link arm's too)
            for a, b in ((base, elbow), (elbow, end)):
                self._add(
                    scn,
                    self.mj.mjtGeom.mjGEOM_CAPSULE,
                    0.005,
                    [*a, z + 0.01],
                    [*b, z + 0.01],
                    PHANTOM_RGBA,
                )
            band_mm = ph[i, 10] if ph.shape[1] > 10 else math.nan
            if math.isfinite(band_mm):
                r = max(band_mm * 1e-3 * magnify, 0.003)
                self._add(scn, self.mj.mjtGeom.mjGEOM_SPHERE, r, [*end, z + 0.01], None, BAND_RGBA)

    def _add(self, scn, kind, size: float, a, b, rgba) -> None:
        mj = self.mj
        if scn.ngeom >= scn.maxgeom:
            return
        g = scn.geoms[scn.ngeom]
        if b is None:
            mj.mjv_initGeom(
                g,
                kind,
                np.array([size, size, size]),
                np.array(a, dtype=float),
                np.eye(3).ravel(),
                np.array(rgba, dtype=np.float32),
            )
        else:
            mj.mjv_initGeom(
                g,
                kind,
                np.zeros(3),
                np.zeros(3),
                np.eye(3).ravel(),
                np.array(rgba, dtype=np.float32),
            )
            mj.mjv_connector(g, kind, size, np.array(a, dtype=float), np.array(b, dtype=float))
        scn.ngeom += 1


class Strip:
    """x_b and det J over the rendered span with a time cursor, the state strip, the
    captions, the session time and the preset."""

    def __init__(self, src: Source, width: int, height: int, t0: float, t1: float) -> None:
        self.src, self.w, self.h, self.t0, self.t1 = src, width, height, t0, t1
        self.bg = Image.new("RGB", (width, height), (250, 250, 247))
        dr = ImageDraw.Draw(self.bg)
        c = src.cols
        k0, k1 = src.at(t0), src.at(t1)
        idx = np.linspace(k0, k1, num=min(width, k1 - k0 + 1)).astype(int)
        rows = max(height // 9, 6)
        self.plot_h = (height - 6 * rows) // 2
        for n, (series, colours, label) in enumerate(
            (
                ([c["x_b"][idx] * 1e3], [(40, 40, 40)], "x_b mm"),
                ([c["det_j_u"][idx], c["det_j_l"][idx]], [(51, 115, 217), (230, 128, 38)], "det J"),
            )
        ):
            top = n * self.plot_h
            lo = min(float(np.min(s)) for s in series)
            hi = max(float(np.max(s)) for s in series)
            span = hi - lo or 1.0
            for s, col in zip(series, colours, strict=True):
                xs = np.linspace(0, width - 1, len(s))
                ys = top + self.plot_h - 4 - (s - lo) / span * (self.plot_h - 8)
                dr.line(list(zip(xs.tolist(), ys.tolist(), strict=True)), fill=col, width=1)
            dr.text((4, top + 2), f"{label}  [{lo:.3g}, {hi:.3g}]", fill=(90, 90, 90))
        for r, (col_name, label) in enumerate(STATES):
            top = 2 * self.plot_h + r * rows
            on = c[col_name][idx] != 0
            if col_name == "sigma_u":
                on = c[col_name][idx] < 0
            xs = np.linspace(0, width - 1, len(on))
            for x, v in zip(xs, on, strict=True):
                if v:
                    dr.line(
                        [(x, top + 1), (x, top + rows - 2)],
                        fill=(200, 60, 60) if col_name == "estop" else (120, 150, 200),
                    )
            dr.text((4, top), label, fill=(70, 70, 70))

        self.pixels = np.asarray(self.bg)

    def into(self, out: NDArray[np.uint8], t: float) -> None:
        """The strip with its time cursor into `out` (its rows of the frame)."""
        out[:] = self.pixels
        x = round((t - self.t0) / max(self.t1 - self.t0, 1e-9) * (self.w - 1))
        out[:, max(x - 1, 0) : x + 1] = (200, 30, 30)


def captions_at(src: Source, t: float) -> list[str]:
    return [text for tc, text in src.captions if tc <= t < tc + CAPTION_S]


def render(
    src: Source, out: Path, opts: Options, progress: Callable[[int, int], None] | None = None
) -> dict[str, float]:
    """Render `src` to `out` (.mp4); returns the frames and where the time went."""
    import imageio_ffmpeg

    t0, t1 = opts.check(src.duration)
    if out.suffix.lower() != ".mp4":
        raise RenderError(f"--out {out}: an .mp4 file")
    if not out.resolve().parent.is_dir():
        raise RenderError(f"--out {out}: its folder does not exist")
    if not os.access(out.resolve().parent, os.W_OK):
        raise RenderError(f"--out {out}: its folder is not writable")
    w, h = opts.width, opts.height
    strip_h = (h // 4) & ~1
    head_h = max(24, h // 12) & ~1  # the time, the preset and the captions, on their own bar
    view_h = h - strip_h - head_h
    scene = Scene(src, w, view_h)
    head_bg = Image.new("RGB", (w, head_h), (236, 236, 230))
    strip = Strip(src, w, strip_h, t0, t1)
    n = max(math.floor((t1 - t0) / opts.speed * opts.fps + 1e-9), 1)
    tmp = out.with_name(f".{out.stem}.part.mp4")  # (ffmpeg reads the format from it)
    writer = imageio_ffmpeg.write_frames(
        str(tmp),
        (w, h),
        fps=opts.fps,
        codec="libx264",
        pix_fmt_out="yuv420p",
        macro_block_size=2,
        ffmpeg_log_level="error",
        quality=7,
    )
    spent = {"draw_s": 0.0, "strip_s": 0.0, "encode_s": 0.0}
    frame = np.empty((h, w, 3), dtype=np.uint8)
    ok = False
    try:
        writer.send(None)
        for i in range(n):
            t = t0 + i * opts.speed / opts.fps
            k = src.at(t)
            a = time.perf_counter()
            view = scene.draw(k, opts.magnify)
            b = time.perf_counter()
            frame[head_h : head_h + view_h] = view
            strip.into(frame[head_h + view_h :], t)
            band = head_bg.copy()
            dr = ImageDraw.Draw(band)
            head = f"t = {t:7.2f} s   preset {src.preset or '-'}   x_b drawn x{opts.magnify:g}"
            dr.text((8, 4), head, fill=(20, 20, 20))
            lines = max((head_h - 4) // 12, 1)
            for j, text in enumerate(captions_at(src, t)[-lines:]):
                dr.text((w // 2, 4 + 12 * j), text, fill=(190, 20, 20))
            frame[:head_h] = np.asarray(band)
            c = time.perf_counter()
            writer.send(frame.tobytes())
            spent["draw_s"] += b - a
            spent["strip_s"] += c - b
            spent["encode_s"] += time.perf_counter() - c
            if progress is not None:
                progress(i + 1, n)
        writer.close()
        ok = True
    finally:
        if not ok:
            try:
                writer.close()
            except Exception:
                pass
            tmp.unlink(missing_ok=True)
    os.replace(tmp, out)
    scene.renderer.close()
    return {"frames": n, "seconds": t1 - t0, **spent}
