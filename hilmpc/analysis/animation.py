"""GIF of the twist along the string through one stick-slip cycle."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from PIL import Image

from hilmpc.analysis.figures import subplots
from hilmpc.units import in_unit

FPS = 12  # frames per second of the GIF


def twist_animation(field_t: np.ndarray, twist: np.ndarray, node_x: np.ndarray,
                    t0: float, t1: float, frames: int, path: Path, title: str,
                    cut_x: float | None = None, speed: tuple | None = None) -> int:
    """Animate theta(x, t) - theta_rig(t) [rad] for t0 <= t <= t1; returns frames written.

    The bit (the deepest node) and the cut at ``cut_x`` [m below the rig] are marked;
    with ``speed`` = (t, bit speed [rad/s], stuck mask) a strip below shows the bit speed
    [rpm] over the animated interval, stick phases shaded, a cursor at the frame's time.
    The title states the time scale: the GIF plays at FPS frames per second, one frame
    every (t1 - t0) / frames of simulated time."""
    sel = np.flatnonzero((field_t >= t0) & (field_t <= t1))
    if len(sel) < 2:
        sel = np.arange(max(0, len(field_t) - frames), len(field_t))
    idx = sel[np.linspace(0, len(sel) - 1, min(frames, len(sel))).round().astype(int)]
    rel = twist - twist[:, :1]
    lo, hi = rel[idx].min(), rel[idx].max()
    pad = 0.05 * (hi - lo + 1e-9)
    frame_dt = float(field_t[idx[-1]] - field_t[idx[0]]) / max(len(idx) - 1, 1)
    scale = FPS * frame_dt  # simulated seconds per second of the GIF
    fig, axes = subplots(2 if speed is not None else 1, 1, figsize=(5.5, 7.5 if speed else 6),
                         squeeze=False,
                         gridspec_kw={"height_ratios": [4, 1]} if speed is not None else {})
    ax = axes[0, 0]
    (line,) = ax.plot(rel[idx[0]], node_x, lw=2)
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_ylim(node_x[-1] * 1.02, node_x[0])
    ax.axhline(node_x[-1], color="k", lw=1.5)
    ax.annotate("bit", (hi + pad, node_x[-1]), xytext=(-3, 2), textcoords="offset points",
                fontsize=7, ha="right")
    if cut_x is not None and node_x[0] < cut_x < node_x[-1]:
        ax.axhline(cut_x, color="C3", ls="--", lw=1.0)
        ax.annotate("cut (actuator)", (hi + pad, cut_x), xytext=(-3, 3),
                    textcoords="offset points", fontsize=7, color="C3", ha="right")
    ax.set_xlabel("twist relative to the rig [rad]")
    ax.set_ylabel("position below the rig [m]")
    title = "\n".join(textwrap.fill(part, 70) for part in title.split("\n"))
    label = ax.set_title(title, fontsize=8)
    ax.grid(alpha=0.3)
    cursor = None
    if speed is not None:
        t_s, omega, stuck = (np.asarray(v) for v in speed)
        win = (t_s >= field_t[idx[0]]) & (t_s <= field_t[idx[-1]])
        ax2 = axes[1, 0]
        ax2.plot(t_s[win], in_unit("rpm") * omega[win], lw=1.0, color="C0")
        ax2.fill_between(t_s[win], 0, 1, where=stuck[win] > 0.5, color="0.6", alpha=0.35,
                         transform=ax2.get_xaxis_transform(), label="bit stuck")
        ax2.set_xlim(field_t[idx[0]], field_t[idx[-1]])
        ax2.set_xlabel("time [s]")
        ax2.set_ylabel("bit speed [rpm]")
        ax2.grid(alpha=0.3)
        ax2.legend(loc="upper right", fontsize=7)
        cursor = ax2.axvline(field_t[idx[0]], color="C3", lw=1.2)
    fig.tight_layout()

    animated = [line, label] + ([cursor] if cursor is not None else [])
    for artist in animated:
        artist.set_animated(True)
    canvas = fig.canvas
    canvas.draw()  # everything but the animated artists: the background of every frame
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in idx:
        line.set_xdata(rel[k])
        label.set_text(f"{title}\nt = {field_t[k]:.2f} s, played at {scale:.2g} x "
                       f"real time ({FPS} frames/s, 1 frame = {1e3 * frame_dt:.0f} ms)")
        if cursor is not None:
            cursor.set_xdata([field_t[k]] * 2)
        canvas.restore_region(background)
        for artist in animated:
            fig.draw_artist(artist)
        images.append(Image.frombuffer("RGBA", canvas.get_width_height(),
                                       bytes(canvas.buffer_rgba())).convert("RGB"))
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=round(1000 / FPS), loop=0)
    return len(idx)
