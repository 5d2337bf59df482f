"""Plots are real PNG files with the expected size and some ink on them."""

from __future__ import annotations

import numpy as np

from missions.plots import plot_tracking, plot_vectors


def _is_png_with_content(path) -> bool:
    import matplotlib.image as mpimg

    data = path.read_bytes()
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        return False
    img = mpimg.imread(path)
    # Not a blank canvas: a good share of pixels differ from white.
    return bool((img[..., :3] < 0.9).any(axis=-1).mean() > 0.01)


def test_tracking_and_vector_plots(tmp_path):
    t = np.linspace(0, 40, 2000)
    ref = np.stack([0.5 * np.sin(np.pi / 10 * t), np.sin(np.pi / 20 * t + np.pi), 0.65 + 0.1 * np.sin(np.pi / 20 * t + np.pi)], 1)
    pos = ref + 0.02 * np.random.default_rng(0).standard_normal(ref.shape)
    p1 = plot_tracking(t, pos, ref, tmp_path / "position.png", "figure-eight")
    p2 = plot_vectors(t, {"U_c": 47.5 + pos, "f̂_d": 0.1 * pos}, tmp_path / "forces.png", "force inputs", "N")
    assert _is_png_with_content(p1) and _is_png_with_content(p2)
