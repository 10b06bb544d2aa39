"""Pictures of an RVE (matplotlib, imported lazily; never imported by the core)."""

from __future__ import annotations

import os
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from .rve import RVE

FAMILY_COLOURS = {1: "#1f77b4", 2: "#2ca02c", 3: "#d62728"}
FAMILY_NAMES = {1: "warp", 2: "weft", 3: "binder"}


def _matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _yarn_samples(rve: RVE, n_u: int = 200, n_sec: int = 12, n_v: int = 48):
    """Per yarn: family, spine points over one period, and section rings at n_sec stations."""
    u = jnp.linspace(0.0, 1.0, n_u)
    us = jnp.linspace(0.0, 1.0, n_sec, endpoint=False)
    v = jnp.linspace(0.0, 1.0, n_v)
    out = []
    for g in rve.groups:
        spine_pts = np.asarray(jax.vmap(lambda y: jax.vmap(y.spine.evaluate)(u))(g.yarns))
        rings = np.asarray(
            jax.vmap(lambda y: jax.vmap(lambda uu: jax.vmap(lambda vv: y.surface(uu, vv))(v))(us))(g.yarns)
        )
        for i, k in enumerate(g.index):
            out.append((k, g.family[i], spine_pts[i], rings[i]))
    return sorted(out, key=lambda t: t[0])


def render_rve(rve: RVE, path: str, title: str = "", dpi: int = 110) -> str:
    """Write a PNG: the yarn centre lines with section rings in 3D, the (x2, x3) section through
    the first binder (or weft) plane, and a top view. Returns ``path``. Written atomically."""
    plt = _matplotlib()
    from matplotlib.patches import Ellipse

    samples = _yarn_samples(rve)
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    fig = plt.figure(figsize=(14, 5.2))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    for _, fam, sp, rings in samples:
        c = FAMILY_COLOURS[fam]
        ax3.plot(sp[:, 0], sp[:, 1], sp[:, 2], color=c, lw=1.2)
        for r in rings:
            ax3.plot(r[:, 0], r[:, 1], r[:, 2], color=c, lw=0.5, alpha=0.7)
    ax3.set_xlabel("x1")
    ax3.set_ylabel("x2")
    ax3.set_zlabel("x3")
    ax3.set_box_aspect((hi - lo) / max(hi - lo))
    ax3.set_title("centre lines and sections")

    # Section x1 = const through the first binder (or weft) plane.
    warp, weft = rve.groups[0], rve.groups[1]
    fam = np.asarray(weft.family)
    pick = int(np.flatnonzero(fam == 3)[0]) if (fam == 3).any() else 0
    x1 = float(weft.yarns.spine.points[pick, 0, 0])
    ax = fig.add_subplot(1, 3, 2)
    l2 = float(rve.lengths[1])
    for j in range(warp.n):
        c = np.asarray(warp.yarns.spine.points[j, 0])
        a, b = float(warp.yarns.section.a[j, 0]), float(warp.yarns.section.b[j, 0])
        for shift in (-l2, 0.0, l2):
            ax.add_patch(Ellipse((c[1] + shift, c[2]), 2 * a, 2 * b, fc="#aec7e8", ec=FAMILY_COLOURS[1], lw=0.8))
    for k, f, sp, _ in samples:
        if f == 1 or abs(sp[0, 0] - x1) > 1e-9:
            continue
        y = rve.yarn(k)
        u = jnp.linspace(0, 1, 400)
        m = np.asarray(jax.vmap(y.spine.evaluate)(u))
        e3 = np.asarray(jax.vmap(lambda uu: y.spine.frame(uu)[2])(u))
        b = float(y.section.b[0])
        col = FAMILY_COLOURS[f]
        ax.plot(m[:, 1], m[:, 2], color=col, lw=1.0)
        ax.fill(
            np.r_[m[:, 1] + b * e3[:, 1], (m[:, 1] - b * e3[:, 1])[::-1]],
            np.r_[m[:, 2] + b * e3[:, 2], (m[:, 2] - b * e3[:, 2])[::-1]],
            color=col,
            alpha=0.35,
            lw=0,
        )
    ax.add_patch(plt.Rectangle((lo[1], lo[2]), hi[1] - lo[1], hi[2] - lo[2], fill=False, ls="--", ec="k", lw=0.8))
    ax.set_xlim(lo[1] - 0.1 * l2, hi[1] + 0.1 * l2)
    ax.set_aspect("equal")
    ax.set_xlabel("x2")
    ax.set_ylabel("x3")
    ax.set_title(f"section x1 = {x1:.3g} (warp ellipses, weft paths)")

    ax = fig.add_subplot(1, 3, 3)
    for _, f, sp, _rings in samples:
        ax.plot(sp[:, 0], sp[:, 1], color=FAMILY_COLOURS[f], lw=1.0)
    ax.add_patch(plt.Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, ls="--", ec="k", lw=0.8))
    ax.set_aspect("equal")
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_title("top view (centre lines; box dashed)")
    handles = [plt.Line2D([], [], color=FAMILY_COLOURS[k], label=FAMILY_NAMES[k]) for k in (1, 2, 3)]
    fig.legend(handles=handles, loc="lower center", ncol=3)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    _atomic_savefig(fig, path, dpi)
    plt.close(fig)
    return path


def _atomic_savefig(fig, path: str, dpi: int) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=folder)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
