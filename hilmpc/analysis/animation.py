"""GIF of the twist along the string through one stick-slip cycle."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter

from hilmpc.analysis.figures import subplots


def twist_animation(field_t: np.ndarray, twist: np.ndarray, node_x: np.ndarray,
                    t0: float, t1: float, frames: int, path: Path, title: str) -> int:
    """Animate theta(x, t) - theta_rig(t) [rad] for t0 <= t <= t1; returns frames written."""
    sel = np.flatnonzero((field_t >= t0) & (field_t <= t1))
    if len(sel) < 2:
        sel = np.arange(max(0, len(field_t) - frames), len(field_t))
    idx = sel[np.linspace(0, len(sel) - 1, min(frames, len(sel))).round().astype(int)]
    rel = twist - twist[:, :1]
    lo, hi = rel[idx].min(), rel[idx].max()
    pad = 0.05 * (hi - lo + 1e-9)
    fig, ax = subplots(figsize=(5, 6))
    (line,) = ax.plot(rel[idx[0]], node_x, lw=2)
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_ylim(node_x[-1], node_x[0])
    ax.set_xlabel("twist relative to the rig [rad]")
    ax.set_ylabel("position below the rig [m]")
    label = ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.subplots_adjust(top=0.88)

    def update(k):
        line.set_xdata(rel[idx[k]])
        label.set_text(f"{title}\nt = {field_t[idx[k]]:.2f} s")
        return line, label

    anim = FuncAnimation(fig, update, frames=len(idx), blit=False)
    anim.save(path, writer=PillowWriter(fps=12))
    return len(idx)
