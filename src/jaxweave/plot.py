"""Pictures of an RVE (matplotlib, imported lazily; never imported by the core)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .rve import RVE

__all__ = ["render_rve", "render_yarns", "render_sections", "render_mesh", "render_strain", "render_coding",
           "render_surfaces", "render_rve_pictures", "render_contact_free",
           "surface_gaps", "region_section", "section_planes", "tet_section", "FAMILY_COLOURS", "CONTACT_COLOUR",
           "RESIN_COLOUR"]

FAMILY_COLOURS = {1: "#1f77b4", 2: "#2ca02c", 3: "#d62728"}
FAMILY_NAMES = {1: "warp", 2: "weft", 3: "binder"}


def _matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _group_samples(yarns, n_u: int, n_sec: int, n_v: int):
    """A group's spine points (n, n_u, 3) and section rings (n, n_sec, n_v, 3): one compiled
    call per group structure."""
    u = jnp.linspace(0.0, 1.0, n_u)
    us = jnp.linspace(0.0, 1.0, n_sec, endpoint=False)
    v = jnp.linspace(0.0, 1.0, n_v)
    spine_pts = jax.vmap(lambda y: jax.vmap(y.spine.evaluate)(u))(yarns)
    rings = jax.vmap(lambda y: jax.vmap(lambda uu: jax.vmap(lambda vv: y.surface(uu, vv))(v))(us))(yarns)
    return spine_pts, rings


@functools.partial(jax.jit, static_argnums=1)
def _path_band(yarn, n: int):
    """A yarn's spine points, normals e3 and half-heights b at ``n`` parameters."""
    u = jnp.linspace(0.0, 1.0, n)
    return jax.vmap(yarn.spine.evaluate)(u), jax.vmap(lambda uu: yarn.spine.frame(uu)[2])(u), yarn.section.radii(u)[1]


def _yarn_samples(rve: RVE, n_u: int = 200, n_sec: int = 12, n_v: int = 48):
    """Per yarn: family, spine points over one period, and section rings at n_sec stations."""
    out = []
    for g in rve.groups:
        spine_pts, rings = (np.asarray(x) for x in _group_samples(g.yarns, n_u, n_sec, n_v))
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
    warp = rve.groups[0]
    x1 = section_planes(rve)[0][1]
    ax = fig.add_subplot(1, 3, 2)
    l2 = float(rve.lengths[1])
    u_plane = (x1 - lo[0]) / (hi[0] - lo[0])  # warp spines: u = x1 / l1
    for j in range(warp.n):
        c = np.asarray(warp.yarns.spine.points[j, 0])
        a, b = (float(r) for r in warp.yarn(j).section.radii(u_plane))
        for shift in (-l2, 0.0, l2):
            ax.add_patch(Ellipse((c[1] + shift, c[2]), 2 * a, 2 * b, fc="#aec7e8", ec=FAMILY_COLOURS[1], lw=0.8))
    for k, f, sp, _ in samples:
        if f == 1 or abs(sp[0, 0] - x1) > 1e-9:
            continue
        m, e3, b = (np.asarray(x) for x in _path_band(rve.yarn(k), 400))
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
    return _finish_figure(plt, fig, handles, title, path, dpi, bottom=0.06)


CONTACT_COLOUR = "#ffb000"


def surface_gaps(rve: RVE, n_u: int = 64, n_v: int = 16, reach: float | None = None):
    """Every yarn's surface on an ``(n_u + 1) x (n_v + 1)`` grid of (u, v) (the last column
    repeats the first: a closed grid) and the distance of each grid point to the nearest other
    yarn (negative inside it), exact where it is at most ``reach`` (default: the smallest section
    radius), ``inf`` where no other yarn comes that near (:func:`jaxweave.contact.sample_gaps`:
    only the points within reach of another yarn's boxes are measured):
    ``[(yarn index, family code, points (n_u+1, n_v+1, 3), gaps (n_u+1, n_v+1))]``."""
    from .contact import sample_gaps

    reach = rve.min_radius() if reach is None else float(reach)
    uu, vv = np.meshgrid(np.arange(n_u + 1) / n_u, np.arange(n_v) / n_v, indexing="ij")
    points, gaps = sample_gaps(rve, (uu, vv), reach)
    close = lambda x: np.concatenate([x, x[:, :1]], axis=1)  # noqa: E731
    family = {k: f for g in rve.groups for k, f in zip(g.index, g.family)}
    return [(k, family[k], close(points[k].reshape(n_u + 1, n_v, 3)), close(gaps[k].reshape(n_u + 1, n_v)))
            for k in sorted(family)]


def render_yarns(rve: RVE, path: str, title: str = "", tol: float | None = None, n_u: int = 64, n_v: int = 16,
                 dpi: int = 110) -> str:
    """The yarn surfaces in 3D, shaded, coloured by family, with the surface where another yarn
    is nearer than ``tol`` (default 5% of the smallest section radius) highlighted: the contacts
    (touching or penetrating) that the contact-free stage and the conforming mesh must resolve.
    ``n_u`` x ``n_v`` surface cells per yarn (the gaps are true distances, Eq. 4, at every grid
    point). Written atomically; returns ``path``."""
    plt = _matplotlib()
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tol = 0.05 * rve.min_radius() if tol is None else float(tol)
    quads, colours = [], []
    n_contact = n_all = 0
    light = np.array([0.4, -0.5, 0.77])
    for _, fam, p, gap in surface_gaps(rve, n_u, n_v, reach=tol):
        q = np.stack([p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]], axis=2)  # (nu, nv, 4, 3)
        normal = np.cross(q[..., 2, :] - q[..., 0, :], q[..., 3, :] - q[..., 1, :])
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-300)
        shade = 0.45 + 0.55 * np.abs(normal @ light)
        touch = np.minimum.reduce([gap[:-1, :-1], gap[1:, :-1], gap[1:, 1:], gap[:-1, 1:]]) < tol
        base = np.where(touch[..., None], to_rgb(CONTACT_COLOUR), to_rgb(FAMILY_COLOURS[fam]))
        quads.append(q.reshape(-1, 4, 3))
        colours.append((base * shade[..., None]).reshape(-1, 3))
        n_contact += int(touch.sum())
        n_all += touch.size
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    ax.add_collection3d(Poly3DCollection(np.concatenate(quads), facecolors=np.concatenate(colours), linewidths=0))
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    pad = 0.08 * (hi - lo)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_zlim(lo[2] - pad[2], hi[2] + pad[2])
    ax.set_box_aspect((hi - lo + 2 * pad) / max(hi - lo + 2 * pad))
    ax.view_init(elev=28, azim=-58)
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_zlabel("x3")
    ax.set_title(f"contacts: {100 * n_contact / n_all:.1f}% of the yarn surface nearer than {tol:.3g} to another yarn")
    present = sorted({f for g in rve.groups for f in g.family})
    handles = [Patch(color=FAMILY_COLOURS[f], label=FAMILY_NAMES[f]) for f in present]
    handles.append(Patch(color=CONTACT_COLOUR, label=f"contact (gap < {tol:.3g})"))
    return _finish_figure(plt, fig, handles, title, path, dpi, bottom=0.05)


RESIN_COLOUR = "#f2e6c9"


def section_planes(rve: RVE) -> list[tuple[int, float]]:
    """The two default cut planes ``(axis, value)``: x1 through the first binder (or weft) yarn's
    plane, and x2 through the warp column nearest the middle of the box."""
    warp, weft = rve.groups[0], rve.groups[1]
    fam = np.asarray(weft.family)
    pick = int(np.flatnonzero(fam == 3)[0]) if (fam == 3).any() else 0
    x1 = float(weft.yarns.spine.points[pick, 0, 0])
    cols = np.unique(np.round(np.asarray(warp.yarns.spine.points[:, 0, 1]), 12))
    mid = float(rve.lo[1] + rve.hi[1]) / 2
    return [(0, x1), (1, float(cols[np.argmin(np.abs(cols - mid))]))]


def region_section(rve: RVE, axis: int, value: float, n: int = 240):
    """The region (0 resin, k yarn k) on a pixel grid of the plane ``x[axis] = value`` over the
    box, from the inside test (Eq. 5): ``(region (n_z, n_h), extent)`` for ``imshow``."""
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    h = 1 - axis  # the in-plane horizontal axis: x2 for an x1 cut, x1 for an x2 cut
    n_z = max(8, int(round(n * (hi[2] - lo[2]) / (hi[h] - lo[h]))))
    xs = lo[h] + (np.arange(n) + 0.5) * (hi[h] - lo[h]) / n
    zs = lo[2] + (np.arange(n_z) + 0.5) * (hi[2] - lo[2]) / n_z
    hh, zz = np.meshgrid(xs, zs)
    pts = np.zeros((hh.size, 3))
    pts[:, axis], pts[:, h], pts[:, 2] = value, hh.ravel(), zz.ravel()
    from .mesh.volume import label_points

    region = label_points(rve, pts).reshape(n_z, n)
    return region, (lo[h], hi[h], lo[2], hi[2])


def render_sections(rve: RVE, path: str, title: str = "", n: int = 240, dpi: int = 110) -> str:
    """Cross-sections of the RVE in an x2-x3 and an x1-x3 plane (:func:`section_planes`), every
    pixel coloured by what the inside test (Eq. 5) finds there: resin or the family of the yarn.
    Written atomically; returns ``path``."""
    plt = _matplotlib()
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Patch

    family = np.zeros(rve.n_yarns + 1, dtype=int)
    for g in rve.groups:
        family[np.asarray(g.index) + 1] = g.family
    palette = np.array([to_rgb(RESIN_COLOUR)] + [to_rgb(FAMILY_COLOURS[f]) for f in (1, 2, 3)])
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5))
    for ax, (axis, value) in zip(axes, section_planes(rve)):
        region, extent = region_section(rve, axis, value, n)
        ax.imshow(palette[family[region]], origin="lower", extent=extent, interpolation="nearest")
        ax.set_aspect("equal")
        ax.set_xlabel("x2" if axis == 0 else "x1")
        ax.set_ylabel("x3")
        share = float((region > 0).mean())
        ax.set_title(f"section x{axis + 1} = {value:.4g}: yarns {100 * share:.1f}% of the section")
    handles = [Patch(color=RESIN_COLOUR, label="resin")]
    handles += [Patch(color=FAMILY_COLOURS[f], label=FAMILY_NAMES[f]) for f in sorted(set(family[1:]))]
    return _finish_figure(plt, fig, handles, title, path, dpi, bottom=0.06)


def _finish_figure(plt, fig, handles, title: str, path: str, dpi: int, bottom: float) -> str:
    """Legend below, title above, saved atomically, closed."""
    fig.legend(handles=handles, loc="lower center", ncol=len(handles))
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    _atomic_savefig(fig, path, dpi)
    plt.close(fig)
    return path


def _atomic_savefig(fig, path: str, dpi: int) -> None:
    from .export import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi)


def tet_section(points: np.ndarray, tets: np.ndarray, axis: int, value: float):
    """The polygons (triangles or quads) where the plane ``x[axis] = value`` cuts the tets, as
    ``(tet index (P,), vertices (P, 4, 3))`` (a triangle repeats its last vertex)."""
    d = points[tets][:, :, axis] - value  # (M, 4)
    cut = np.where((d.min(axis=1) < 0) & (d.max(axis=1) > 0))[0]
    pairs = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    p = points[tets[cut]]  # (C, 4, 3)
    da, db = d[cut][:, pairs[:, 0]], d[cut][:, pairs[:, 1]]
    crosses = (da < 0) != (db < 0)
    t = np.where(crosses, da / np.where(crosses, da - db, 1.0), 0.0)
    x = p[:, pairs[:, 0]] + t[..., None] * (p[:, pairs[:, 1]] - p[:, pairs[:, 0]])  # (C, 6, 3)
    # 3 or 4 crossing edges per tet: order their points by angle around their centre; the
    # non-crossing slots sort last and a triangle's fourth slot repeats its third point.
    n = crosses.sum(axis=1)
    c = np.sum(np.where(crosses[..., None], x, 0.0), axis=1) / n[:, None]
    other = [a for a in range(3) if a != axis]
    ang = np.arctan2(x[..., other[1]] - c[:, None, other[1]], x[..., other[0]] - c[:, None, other[0]])
    order = np.argsort(np.where(crosses, ang, np.inf), axis=1)[:, :4]
    order[:, 3] = np.where(n == 3, order[:, 2], order[:, 3])
    return cut, np.take_along_axis(x, order[..., None], axis=1)


def render_mesh(mesh, quality: np.ndarray, path: str, title: str = "", dpi: int = 110) -> str:
    """Two cross-sections of a labelled tet mesh (x1-x3 at mid x2, x2-x3 at mid x1), tets
    coloured by family with their edges, and the Eq. 6 quality histogram."""
    plt = _matplotlib()
    from matplotlib.collections import PolyCollection

    colours = {0: RESIN_COLOUR, **FAMILY_COLOURS}
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), gridspec_kw={"width_ratios": [1.3, 1.3, 1]})
    mid = (mesh.lo + mesh.hi) / 2
    for ax, (axis, name, other) in zip(axes[:2], [(1, "x2", (0, 2)), (0, "x1", (1, 2))]):
        idx, polys = tet_section(mesh.points, mesh.tets, axis, float(mid[axis]))
        fam = mesh.family[idx] if mesh.family is not None else np.minimum(mesh.region[idx], 1)
        pc = PolyCollection(polys[:, :, list(other)], facecolors=[colours[int(f)] for f in fam],
                            edgecolors="k", linewidths=0.15)
        ax.add_collection(pc)
        ax.set_xlim(mesh.lo[other[0]], mesh.hi[other[0]])
        ax.set_ylim(mesh.lo[other[1]], mesh.hi[other[1]])
        ax.set_aspect("equal")
        ax.set_title(f"section {name} = {mid[axis]:.3g} ({len(idx)} tets cut)")
        ax.set_xlabel(["x1", "x2", "x3"][other[0]])
        ax.set_ylabel("x3")
    ax = axes[2]
    ax.hist(quality, bins=50, range=(0, 1), color="#555555")
    ax.axvline(0.2, color="r", lw=1, label="q = 0.2")
    ax.set_yscale("log")
    ax.set_xlabel("q = alpha r_in / h_max (Eq. 6)")
    ax.set_title(f"{len(quality)} tets, min q {quality.min():.3f}")
    ax.legend()
    from matplotlib.patches import Patch

    handles = [Patch(color=colours[0], label="resin")] + [
        Patch(color=FAMILY_COLOURS[f], label=FAMILY_NAMES[f]) for f in sorted(FAMILY_COLOURS)
    ]
    return _finish_figure(plt, fig, handles, title, path, dpi, bottom=0.07)


def render_strain(points: np.ndarray, tets: np.ndarray, value: np.ndarray, path: str, title: str = "",
                  dpi: int = 110) -> str:
    """A per-tet field (a strain component of a homogenisation load case) on the three mid-box
    sections, one colour scale from the 1st to the 99th percentile."""
    plt = _matplotlib()
    from matplotlib.collections import PolyCollection

    lo, hi = points.min(axis=0), points.max(axis=0)
    mid = (lo + hi) / 2
    vmin, vmax = np.percentile(value, [1, 99])
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    names = ("x1", "x2", "x3")
    pc = None
    for ax, (axis, other) in zip(axes, [(2, (0, 1)), (1, (0, 2)), (0, (1, 2))]):
        idx, polys = tet_section(points, tets, axis, float(mid[axis]))
        pc = PolyCollection(polys[:, :, list(other)], array=value[idx], cmap="viridis", edgecolors="none")
        pc.set_clim(vmin, vmax)
        ax.add_collection(pc)
        ax.set_xlim(lo[other[0]], hi[other[0]])
        ax.set_ylim(lo[other[1]], hi[other[1]])
        ax.set_aspect("equal")
        ax.set_title(f"section {names[axis]} = {mid[axis]:.3g}")
        ax.set_xlabel(names[other[0]])
        ax.set_ylabel(names[other[1]])
    fig.colorbar(pc, ax=list(axes), shrink=0.8)
    if title:
        fig.suptitle(title)
    _atomic_savefig(fig, path, dpi)
    plt.close(fig)
    return path


def render_coding(weave, path: str, title: str = "", dpi: int = 110) -> str:
    """The coding matrix as a weave diagram: one row per weft/binder yarn, one cell per warp
    column, coloured by the warp layer the yarn passes (dark: above it, light: below it), with the
    code written in the cell and the row's family and x1 stack on the left."""
    plt = _matplotlib()
    from matplotlib.patches import Patch

    coding = np.asarray(weave.coding)
    n_rows, n_cols = coding.shape
    layer, above = coding // 2, coding % 2 == 1
    cmap = plt.get_cmap("viridis", max(2, weave.n_layers))
    rgb = np.array([[cmap(int(layer[i, j]))[:3] for j in range(n_cols)] for i in range(n_rows)])
    rgb = np.where(above[..., None], rgb * 0.75, 0.55 + 0.45 * rgb)
    fig, ax = plt.subplots(figsize=(max(6.0, 2.5 + 0.55 * n_cols), 1.4 + 0.38 * n_rows))
    ax.imshow(rgb, aspect="auto", interpolation="nearest")
    for i in range(n_rows):
        for j in range(n_cols):
            ax.text(j, i, f"{layer[i, j]}{'+' if above[i, j] else '-'}", ha="center", va="center", fontsize=8,
                    color="white" if above[i, j] else "black")
    ax.set_xticks(range(n_cols), [f"col {j}" for j in range(n_cols)], fontsize=7)
    ax.set_yticks(range(n_rows), [f"{weave.weft_family[i]} {i} (stack {weave.weft_stack[i]})" for i in range(n_rows)],
                  fontsize=7)
    ax.set_xlabel("warp column (x2)")
    handles = [Patch(color=cmap(lay)[:3], label=f"layer {lay}") for lay in range(weave.n_layers)]
    return _finish_figure(plt, fig, handles[:8], title or f"{weave.name}: coding (+ above, - below)", path, dpi,
                          bottom=0.12)


def render_surfaces(surface, forest, path: str, title: str = "", dpi: int = 110) -> str:
    """The surface stage in two pictures (paper Figs. 17 and 27): one yarn's multi-quadtree in
    its parameter space (U along the spine, V around the section), cells shaded by level and the
    cells in contact with another yarn in red; and the box face x1 = lo (for a box trimmed in x3,
    the trim plane x3 = hi, Fig. 28; for a box periodic in x3, x1 = lo again, where the pieces
    that came through the trim planes show, Fig. 23b), its yarn caps coloured and the resin part
    graded from them.

    ``forest`` is that yarn's :class:`jaxweave.mesh.surface.YarnForest`."""
    plt = _matplotlib()
    from matplotlib.collections import PatchCollection, PolyCollection
    from matplotlib.patches import Patch, Rectangle

    fig, axes = plt.subplots(1, 2, figsize=(15, 5.2), gridspec_kw={"width_ratios": [1.6, 1]})
    ax = axes[0]
    f = forest.forest
    leaves = f.leaves()
    nu, nv = f.shape
    du, dv = forest.length / nu, 1.0 / nv
    touch = forest.contact[leaves.i0, leaves.j0]
    grey = plt.get_cmap("Greys")
    rects = [Rectangle((i * du, j * dv), s * du, s * dv) for i, j, s in zip(leaves.i0, leaves.j0, leaves.size)]
    colours = [
        "#ff7f0e" if t else grey(0.15 + 0.5 * lv / max(1, f.max_level)) for t, lv in zip(touch, leaves.level)
    ]
    ax.add_collection(PatchCollection(rects, facecolors=colours, edgecolors="k", linewidths=0.15))
    ax.set_xlim(0, forest.length)
    ax.set_ylim(0, 1)
    ax.set_xlabel("U (arc length along the spine)")
    ax.set_ylabel("V / L^c (around the section)")
    ax.set_title(
        f"yarn {forest.index + 1}: {len(leaves)} cells, levels 0-{f.max_level}, {int(touch.sum())} in contact"
    )
    ax = axes[1]
    p, t = surface.points, surface.triangles
    x3_face = surface.info.get("trimmed") and not surface.info.get("periodic_x3")
    a, value = (2, surface.hi[2]) if x3_face else (0, surface.lo[0])
    b, c = (a + 1) % 3, (a + 2) % 3
    on = np.all(p[t][:, :, a] == value, axis=1)
    tri = p[t[on]][:, :, [b, c]]
    region = surface.side_a[on]
    families = surface.info.get("families", {})
    face_col = [RESIN_COLOUR if r == 0 else FAMILY_COLOURS.get(families.get(int(r), 1), "#1f77b4") for r in region]
    ax.add_collection(PolyCollection(tri, facecolors=face_col, edgecolors="k", linewidths=0.1))
    ax.set_xlim(surface.lo[b], surface.hi[b])
    ax.set_ylim(surface.lo[c], surface.hi[c])
    ax.set_aspect("equal")
    ax.set_xlabel(f"x{b + 1}")
    ax.set_ylabel(f"x{c + 1}")
    ax.set_title(f"box face x{a + 1} = {value:.3g}: {int(on.sum())} triangles")
    present = sorted({families.get(int(r), 1) for r in region if r > 0})
    handles = [Patch(color="#ff7f0e", label="cells in contact"), Patch(color=RESIN_COLOUR, label="resin face")] + [
        Patch(color=FAMILY_COLOURS[k], label=f"{FAMILY_NAMES[k]} caps") for k in present
    ]
    return _finish_figure(plt, fig, handles, title, path, dpi, bottom=0.08)


def render_rve_pictures(rve: RVE, weave, out: str) -> dict:
    """``out/rve.png`` (centre lines, a section, the top view), ``out/yarns.png`` (the surfaces
    in 3D, contacts highlighted), ``out/sections.png`` (yarns and resin in an x2-x3 and an x1-x3
    plane, from the inside test) and ``out/coding.png`` (the weave diagram, when ``weave`` has a
    coding: a TexGen model has none): name -> path."""
    import os

    files = {"picture": render_rve(rve, os.path.join(out, "rve.png"), title=weave.name),
             "yarns_3d": render_yarns(rve, os.path.join(out, "yarns.png"), title=weave.name),
             "sections": render_sections(rve, os.path.join(out, "sections.png"), title=weave.name)}
    if hasattr(weave, "coding"):
        files["weave_diagram"] = render_coding(weave, os.path.join(out, "coding.png"))
    return files


def render_contact_free(res, out: str, name: str) -> str:
    """``out/yarns.png``: the contact-free surfaces of ``res`` (an inflate result) in 3D, where
    yarns meet (gap below two detection offsets) highlighted."""
    import os

    return render_yarns(res.rve, os.path.join(out, "yarns.png"), title=f"{name}: contact-free", tol=2 * res.offset)
