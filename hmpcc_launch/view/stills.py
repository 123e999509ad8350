"""Slide-sized animations of a run folder: GIF (Pillow) or MP4 (imageio-ffmpeg's ffmpeg).

Each frame, 1280 x 720 px by default, shows what the live view shows: the density, obstacles,
each robot's limited cell, plan and heading in its own colour, humans with their predicted 1-σ
ellipses, D_s intrusions (orange ring) and contacts (red cross); beside it a legend and H and E
over time with the current time marked.  The frames come from the same `scene.FrameBuilder` as
the page, so the two never disagree.  Matplotlib (Agg) draws; it is in the extras ``plot`` and
``view``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hmpcc_launch.view.palette import BOUNDARY, CONTACT, HUMAN, INTRUSION, OBSTACLE, robot_color
from hmpcc_launch.view.replay import ReplaySource

SIZE = (1280, 720)  # [px]
DPI = 100
MAX_FRAMES = 120  # longer runs are subsampled (the frame rate keeps real time)


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise ImportError("animations need matplotlib: pip install -e '.[view]'") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _frame_steps(steps: list[int], max_frames: int) -> list[int]:
    stride = max(1, math.ceil(len(steps) / max_frames))
    out = steps[::stride]
    if out[-1] != steps[-1]:
        out.append(steps[-1])
    return out


class _Canvas:
    """One figure: the scene on the left, legend and H/E on the right; `draw(frame)`."""

    def __init__(self, src: ReplaySource, size: tuple[int, int]):
        plt = _pyplot()
        self.src = src
        self.m = src.map
        w, h = size
        self.fig = plt.figure(figsize=(w / DPI, h / DPI), dpi=DPI)
        side = 1.0 - 0.03 - (h - 30) / w  # the scene takes a square of the height
        self.ax = self.fig.add_axes((0.01, 0.02, 0.98 - side, 0.94))
        self.ax_leg = self.fig.add_axes((1.0 - side + 0.01, 0.52, side - 0.03, 0.44))
        self.ax_h = self.fig.add_axes((1.0 - side + 0.06, 0.29, side - 0.08, 0.19))
        self.ax_e = self.fig.add_axes((1.0 - side + 0.06, 0.06, side - 0.08, 0.19))
        self._static()
        self.fig.canvas.draw()  # once: every frame starts from this background (blitting)
        self._background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def _static(self) -> None:
        from matplotlib.patches import Circle, Polygon

        from hmpcc_launch.view.scene import density_grid

        ax, m = self.ax, self.m
        phi, (x0, y0, x1, y1) = density_grid(m)
        ax.imshow(np.ma.masked_invalid(phi), extent=(x0, x1, y0, y1), origin="upper",
                  cmap="Greens", alpha=0.5, interpolation="bilinear", zorder=0)
        for poly in m.polygons:
            ax.add_patch(Polygon(poly, closed=True, facecolor=OBSTACLE, edgecolor="none",
                                 zorder=3))
        for cx, cy, r in m.circles:
            ax.add_patch(Circle((cx, cy), r, facecolor=OBSTACLE, edgecolor="none", zorder=3))
        b = np.vstack([m.boundary, m.boundary[:1]])
        ax.plot(b[:, 0], b[:, 1], color=BOUNDARY, lw=1.5, zorder=3)
        pad = 0.02 * max(x1 - x0, y1 - y0)
        ax.set(xlim=(x0 - pad, x1 + pad), ylim=(y0 - pad, y1 + pad), aspect="equal")
        ax.set_xticks([])
        ax.set_yticks([])
        pts = np.array([p for p in self.src.points if p[2] is not None], float).reshape(-1, 4)
        for axis, k, name, color in ((self.ax_h, 2, "H", "tab:blue"),
                                     (self.ax_e, 3, "E", "tab:green")):
            axis.plot(pts[:, 1], pts[:, k], color=color, lw=1.5)
            axis.set_ylabel(name)
            axis.grid(alpha=0.3)
            axis.tick_params(labelsize=8)
        self.ax_e.set_xlabel("t [s]", fontsize=9)
        self.ax_e.set_ylim(0.0, 1.02)
        for e in self.src.events:
            if e["kind"] in ("contact", "intrusion"):
                for axis in (self.ax_h, self.ax_e):
                    axis.axvline(e["t"], color=CONTACT if e["kind"] == "contact" else INTRUSION,
                                 lw=0.8, alpha=0.6)
        self._legend()
        self.fig.suptitle(self.m.title, x=0.01, ha="left", fontsize=11)

    def _legend(self) -> None:
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        ids = sorted({int(i) for i in self.src.run.states["id"][
            self.src.run.states["kind"] == "robot"]})
        handles = [Line2D([], [], marker="o", ls="-", color=robot_color(i), mec="white", ms=8,
                          label=f"robot {i}") for i in ids]
        handles += [
            Line2D([], [], marker="o", ls="none", color=HUMAN, ms=9, label="human"),
            Line2D([], [], marker="o", ls="none", mfc="none", mec=HUMAN, ms=11,
                   label="predicted 1-σ"),
            Patch(facecolor=OBSTACLE, label="obstacle"),
            Patch(facecolor="0.9", edgecolor="0.4", label="limited cell"),
            Line2D([], [], marker="o", ls="none", mfc="none", mec=INTRUSION, mew=2, ms=11,
                   label="D_s intrusion"),
            Line2D([], [], marker="x", ls="none", color=CONTACT, mew=2.5, ms=9, label="contact"),
        ]
        self.ax_leg.axis("off")
        self.ax_leg.legend(handles=handles, loc="upper left", ncol=2 if len(ids) <= 12 else 3,
                           fontsize=8, frameon=False)

    def draw(self, f: dict) -> np.ndarray:
        """Draw one frame (a `FrameBuilder` dict); the image (H, W, 3) uint8."""
        from matplotlib.collections import EllipseCollection, PolyCollection

        ax, m, mv = self.ax, self.m, []
        polys, fills, edges = [], [], []
        for r in f["robots"]:
            for ring in r["cell"]:
                polys.append(ring)
                fills.append(_rgba(r["c"], 0.16))
                edges.append(_rgba(r["c"], 0.8))
        mv.append(ax.add_collection(PolyCollection(polys, facecolors=fills, edgecolors=edges,
                                                   linewidths=0.8, zorder=1)))
        for p in f["preds"]:
            e = np.asarray(p["e"], float).reshape(-1, 3)
            fade = np.linspace(0.8, 0.2, len(e))
            mv.append(ax.add_collection(EllipseCollection(
                2 * e[:, 0], 2 * e[:, 1], np.degrees(e[:, 2]), units="xy",
                offsets=np.asarray(p["m"], float), offset_transform=ax.transData,
                facecolors="none", edgecolors=[_rgba(HUMAN, a) for a in fade], linewidths=0.8,
                zorder=4)))
        for r in f["robots"]:
            if r["plan"]:
                path = np.vstack([[r["x"], r["y"]], r["plan"]])
                mv += ax.plot(path[:, 0], path[:, 1], color=r["c"], lw=2, zorder=5)
            if r["intr"]:
                mv += ax.plot(r["x"], r["y"], "o", mfc="none", mec=INTRUSION, mew=2,
                              ms=2 * m.safety_distance * self._px_per_m() * 72 / DPI, zorder=6)
        for e in self.src.events:
            if e["kind"] == "contact" and e["step"] <= f["step"] and e["x"] is not None:
                mv += ax.plot(e["x"], e["y"], "x", color=CONTACT, mew=3, ms=12, zorder=9)
        hxy = np.array([[h["x"], h["y"]] for h in f["humans"]]).reshape(-1, 2)
        if len(hxy):
            d = np.full(len(hxy), 2 * m.human_radius)
            mv.append(ax.add_collection(EllipseCollection(
                d, d, np.zeros(len(d)), units="xy", offsets=hxy, offset_transform=ax.transData,
                facecolors=HUMAN, edgecolors="white", linewidths=1, zorder=7)))
        mv += self._robots(f)
        mv.append(ax.text(0.01, 0.99, f"t = {f['t']:.1f} s", transform=ax.transAxes,
                          va="top", fontsize=12, zorder=10,
                          bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"}))
        for axis in (self.ax_h, self.ax_e):
            mv.append(axis.axvline(f["t"], color="0.3", lw=1))
        canvas = self.fig.canvas
        canvas.restore_region(self._background)
        for a in sorted(mv, key=lambda a: a.get_zorder()):
            a.axes.draw_artist(a)
        image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
        for a in mv:
            a.remove()
        return image

    def _robots(self, f: dict) -> list:
        ax, out = self.ax, []
        if not f["robots"]:
            return out
        xy = np.array([[r["x"], r["y"]] for r in f["robots"]])
        colors = [r["c"] for r in f["robots"]]
        if self.m.heading:
            th = np.array([r["th"] for r in f["robots"]])
            out.append(ax.quiver(xy[:, 0], xy[:, 1], np.cos(th), np.sin(th), color="0.15",
                                 scale=28, width=0.004, zorder=7))
        out.append(ax.scatter(xy[:, 0], xy[:, 1], s=90, c=colors, edgecolors="white",
                              linewidths=1.5, zorder=8))
        for r in f["robots"]:
            out.append(ax.annotate(str(r["id"]), (r["x"], r["y"]), xytext=(6, 6),
                                   textcoords="offset points", fontsize=9, zorder=9))
        return out

    def _px_per_m(self) -> float:
        x0, x1 = self.ax.get_xlim()
        return self.ax.get_window_extent().width / (x1 - x0)


def _exact_colors(src: ReplaySource) -> list[str]:
    st = src.run.states
    ids = sorted({int(i) for i in st["id"][st["kind"] == "robot"]})[:200]
    return sorted({*(robot_color(i) for i in ids), HUMAN, OBSTACLE, BOUNDARY, INTRUSION, CONTACT,
                   "#ffffff", "#000000", "#262626"})


def _rgba(color: str, alpha: float) -> tuple:
    c = color.lstrip("#")
    return (int(c[0:2], 16) / 255, int(c[2:4], 16) / 255, int(c[4:6], 16) / 255, alpha)


def render_animation(run_dir: str | Path, out_path: str | Path, size: tuple[int, int] = SIZE,
                     max_frames: int = MAX_FRAMES, fps: float | None = None) -> Path:
    """Write an animation of a run folder: GIF, or MP4 when ``out_path`` ends in .mp4 (needs
    imageio-ffmpeg).  At most ``max_frames`` frames; by default they play in real time."""
    import json

    out = Path(out_path)
    src = ReplaySource(run_dir)
    steps = _frame_steps(src.run.steps, max_frames)
    stride = steps[1] - steps[0] if len(steps) > 1 else 1
    fps = fps or max(1.0, 1.0 / (src.map.dt * stride))
    canvas = _Canvas(src, size)
    try:
        frames = (canvas.draw(json.loads(src.frame_at(s))["frame"]) for s in steps)
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix.lower() == ".mp4":
            _write_mp4(out, frames, size, fps)
        else:
            _write_gif(out, frames, fps, _exact_colors(src))
    finally:
        import matplotlib.pyplot as plt

        plt.close(canvas.fig)
    return out


def _gif_palette(first, exact: list[str]):
    """A palette image: the exact colours (robots, humans, obstacles...) and the rest of the
    256 entries from a median cut of the first frame."""
    from PIL import Image

    fixed = [int(c.lstrip("#")[i:i + 2], 16) for c in exact for i in (0, 2, 4)]
    cut = Image.fromarray(first).quantize(colors=256 - len(exact), method=Image.Quantize.MEDIANCUT)
    pal = Image.new("P", (1, 1))
    pal.putpalette(fixed + cut.getpalette()[: 3 * (256 - len(exact))])
    return pal


def _write_gif(out: Path, frames, fps: float, exact: list[str], dither: bool = False) -> None:
    from PIL import Image

    images, palette = [], None
    for f in frames:  # one palette for all frames: no flicker, exact agent colours
        if palette is None:
            palette = _gif_palette(f, exact)
        images.append(Image.fromarray(f).quantize(
            palette=palette, dither=Image.Dither.FLOYDSTEINBERG if dither else Image.Dither.NONE))
    images[0].save(out, save_all=True, append_images=images[1:], loop=0,
                   duration=round(1000.0 / fps), disposal=1)


def _write_mp4(out: Path, frames, size: tuple[int, int], fps: float) -> None:
    try:
        import imageio_ffmpeg
    except ImportError:
        raise ImportError("MP4 needs imageio-ffmpeg: pip install -e '.[view]'") from None
    writer = imageio_ffmpeg.write_frames(str(out), size, fps=fps, codec="libx264",
                                         pix_fmt_out="yuv420p", quality=7,
                                         ffmpeg_log_level="error")
    writer.send(None)
    for f in frames:
        writer.send(np.ascontiguousarray(f))
    writer.close()
