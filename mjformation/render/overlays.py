"""What the video draws besides MuJoCo's own geoms: formation links from the slot geometry, the
legend, the scale bar and nice round lengths.

The legend and the scale bar are 2-D image overlays (PIL, drawn into the frame after the GL
read-back): the legend is drawn once into an RGBA patch and alpha-blended into every frame;
the scale bar is redrawn only when its length in pixels changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from mjformation.formation.automaton import shape_links

Links = list[tuple[int, int]]


def formation_links(offsets: np.ndarray, tol: float = 0.05) -> Links:
    """Links (i, j), i < j, of a formation drawn from its slot geometry ``offsets`` (N, d).

    Slots no farther apart than (1 + tol) times the largest nearest-neighbour distance are
    joined (:func:`mjformation.formation.automaton.shape_links`): a circle / polygon gives its
    ring, a line its consecutive pairs, a grid its 4-neighbours, a cube its 12 edges. Slots
    that coincide (or non-finite rows) are left out of the test so they cannot collapse it.
    """
    pts = np.asarray(offsets, float)
    n = len(pts)
    if n < 2:
        return []
    ok = np.all(np.isfinite(pts), axis=1)
    keep = np.nonzero(ok)[0]
    if len(keep) < 2:
        return []
    sub = pts[keep]
    # merge coincident slots: only the first of each coincident set takes part
    scale = float(np.ptp(sub, axis=0).max()) or 1.0
    dist = np.linalg.norm(sub[:, None] - sub[None], axis=-1)
    dup = np.triu(dist <= 1e-9 * scale, 1).any(axis=0)
    keep, sub = keep[~dup], sub[~dup]
    if len(keep) < 2:
        return []
    return [(int(keep[a]), int(keep[b])) for a, b in shape_links(sub, tol)]


def nice_length(target: float) -> float:
    """The 1-2-5 x 10^k length closest to (and not above) ``target`` > 0."""
    if not target > 0 or not math.isfinite(target):
        return 1.0
    k = math.floor(math.log10(target))
    return max(m * 10.0**k for m in (1, 2, 5, 10) if m * 10.0**k <= target * (1 + 1e-12))


def format_length(length: float) -> str:
    """``length`` [scene units] as a short label: '5', '0.2', '20'."""
    return f"{length:g}"


def load_font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    """PIL's default font at ``size`` px (a bitmap font on Pillow < 10.1 or without FreeType)."""
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):
        return ImageFont.load_default()


def blend_patch(frame: np.ndarray, patch: np.ndarray, x0: int, y0: int) -> None:
    """Alpha-blend the RGBA uint8 ``patch`` into ``frame`` with its top-left at (x0, y0)."""
    h, w = patch.shape[:2]
    H, W = frame.shape[:2]
    x1, y1 = min(W, x0 + w), min(H, y0 + h)
    x0c, y0c = max(0, x0), max(0, y0)
    if x1 <= x0c or y1 <= y0c:
        return
    p = patch[y0c - y0:y1 - y0, x0c - x0:x1 - x0]
    a = p[..., 3:4].astype(np.uint16)
    region = frame[y0c:y1, x0c:x1]
    region[:] = ((p[..., :3].astype(np.uint16) * a + region.astype(np.uint16) * (255 - a))
                 // 255).astype(np.uint8)


def _rgb(c: Sequence[float]) -> tuple[int, int, int]:
    return tuple(int(round(255 * float(x))) for x in c[:3])  # type: ignore[return-value]


def legend_patch(font_size: int, agent_rgba: Sequence[float], slot_rgba: Sequence[float],
                 link_rgba: Sequence[float], path_rgba: Sequence[float],
                 centre_rgba: Sequence[float], trail: bool, floor_tile: float | None,
                 shadows: bool) -> np.ndarray:
    """(h, w, 4) uint8 RGBA legend: symbol and name per entry on a translucent white box."""
    font = load_font(font_size)
    entries = ["agent", "slot (reference)", "formation link", "reference path (centre)",
               "formation centre"]
    if trail:
        entries.insert(1, "trail")
    if shadows:
        entries.append("drop line / shadow")
    if floor_tile:
        entries.append(f"floor square {format_length(floor_tile)}")
    probe = ImageDraw.Draw(Image.new("L", (1, 1)))
    line_h = int(round(1.35 * font_size))
    sym_w = int(round(1.8 * font_size))
    pad = max(4, font_size // 3)
    text_w = max(probe.textbbox((0, 0), e, font=font)[2] for e in entries)
    w = pad * 3 + sym_w + text_w
    h = pad * 2 + line_h * len(entries)
    img = Image.new("RGBA", (w, h), (255, 255, 255, 200))
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, w - 1, h - 1], outline=(120, 120, 120, 220))
    r = max(3, font_size // 3)
    for k, name in enumerate(entries):
        cy = pad + k * line_h + line_h // 2
        cx = pad + sym_w // 2
        x0, x1 = pad, pad + sym_w
        if name == "agent":
            draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=_rgb(agent_rgba) + (255,),
                         outline=(40, 40, 40, 255))
        elif name == "trail":
            for s in range(x1 - x0):
                a = int(255 * 0.8 * s / max(x1 - x0 - 1, 1))
                draw.line([x0 + s, cy, x0 + s, cy], fill=_rgb(agent_rgba) + (a,), width=3)
        elif name.startswith("slot"):
            rs = max(2, int(round(0.6 * r)))
            draw.ellipse([cx - rs, cy - rs, cx + rs, cy + rs],
                         fill=_rgb(slot_rgba) + (int(255 * float(slot_rgba[3])),))
        elif name == "formation link":
            draw.line([x0, cy, x1, cy], fill=_rgb(link_rgba) + (255,), width=3)
        elif name.startswith("reference path"):
            dash = max(3, sym_w // 5)
            for s in range(x0, x1, 2 * dash):
                draw.line([s, cy, min(s + dash, x1), cy], fill=_rgb(path_rgba) + (255,),
                          width=2)
        elif name == "formation centre":
            draw.line([cx - r, cy, cx + r, cy], fill=_rgb(centre_rgba) + (255,), width=2)
            draw.line([cx, cy - r, cx, cy + r], fill=_rgb(centre_rgba) + (255,), width=2)
        elif name.startswith("drop line"):
            draw.ellipse([cx - r, cy + r // 2 - 2, cx + r, cy + r // 2 + 2],
                         fill=(120, 120, 125, 255))
            draw.line([cx, cy - r, cx, cy + r // 2], fill=_rgb(agent_rgba) + (255,), width=1)
            draw.ellipse([cx - 2, cy - r - 2, cx + 2, cy - r + 2],
                         fill=_rgb(agent_rgba) + (255,))
        elif name.startswith("floor square"):
            q = r + 1
            draw.rectangle([cx - q, cy - q, cx + q, cy + q], fill=(214, 217, 222, 255),
                           outline=(150, 150, 150, 255))
        draw.text((x1 + pad, cy), name, fill=(20, 20, 20, 255), font=font, anchor="lm")
    return np.asarray(img).copy()


def scale_bar_patch(font_size: int, length_px: int, label: str) -> np.ndarray:
    """(h, w, 4) uint8 RGBA scale bar ``length_px`` long with end ticks and ``label`` above."""
    font = load_font(font_size)
    probe = ImageDraw.Draw(Image.new("L", (1, 1)))
    tw = probe.textbbox((0, 0), label, font=font)[2]
    pad = max(3, font_size // 4)
    w = max(length_px, tw) + 2 * pad
    h = font_size + 3 * pad + 6
    img = Image.new("RGBA", (w, h), (255, 255, 255, 190))
    draw = ImageDraw.Draw(img)
    x0 = (w - length_px) // 2
    x1 = x0 + length_px
    yb = h - pad - 3
    draw.text((w // 2, pad), label, fill=(20, 20, 20, 255), font=font, anchor="mt")
    draw.rectangle([x0, yb - 1, x1, yb + 1], fill=(20, 20, 20, 255))
    draw.line([x0, yb - 5, x0, yb + 2], fill=(20, 20, 20, 255), width=2)
    draw.line([x1, yb - 5, x1, yb + 2], fill=(20, 20, 20, 255), width=2)
    return np.asarray(img).copy()
