"""Figures like the paper's: position vs desired per axis, force inputs, DNN outputs (PNG)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on these machines
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

AXES = ("x", "y", "z")


def plot_tracking(t_s: np.ndarray, pos_enu_m: np.ndarray, ref_enu_m: np.ndarray, path: Path, title: str) -> Path:
    """Paper Fig. (a): multirotor position against the desired trajectory, one panel per axis."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i, ax in enumerate(axes[:3]):
        ax.plot(t_s, ref_enu_m[:, i], "k--", lw=1.2, label=f"$p_{{{AXES[i]}d}}$ desired")
        ax.plot(t_s, pos_enu_m[:, i], "C0", lw=1.2, label=f"$p_{AXES[i]}$ actual")
        ax.set_ylabel(f"{AXES[i]} (m)")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    err = np.linalg.norm(pos_enu_m - ref_enu_m, axis=1)
    axes[3].plot(t_s, err, "C3", lw=1.0)
    axes[3].set_ylabel("|e1| (m)")
    axes[3].ticklabel_format(axis="y", useOffset=False)
    axes[3].set_xlabel("time (s)")
    axes[3].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_vectors(t_s: np.ndarray, series: Mapping[str, np.ndarray], path: Path, title: str, unit: str) -> Path:
    """Paper Fig. (b)/(c): 3-vectors over time (force inputs U_c, DNN output f̂_d, μ ...)."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, ax in enumerate(axes):
        for n, (label, values) in enumerate(series.items()):
            ax.plot(t_s, values[:, i], f"C{n}", lw=1.0, label=f"{label} {AXES[i]}")
        ax.set_ylabel(f"{AXES[i]} ({unit})")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
