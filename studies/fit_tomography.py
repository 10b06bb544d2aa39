"""Fit yarn spines and section radii a(u), b(u) to tomography-derived sections (issue 7, study 1).

Input: the contours of yarn cross-sections observed in parallel slices, planes normal to x1 for
yarns running along x1 (warp) and normal to x2 for yarns running along x2 (weft, binder), as the
paper describes. The format (:func:`save_sections` / :func:`load_sections`) is an NPZ with

* ``points`` (N, 3): contour points in box coordinates, each yarn's points in one periodic image
  (near each other in the transverse direction; any position along the running direction);
* ``yarn`` (N,): the yarn each point belongs to (0-based, as the user's segmentation labels it);
* ``slice`` (N,): the slice it was read from (only used for the initial guess and the maps);
* ``axis`` (n_yarns,): the running axis of every yarn (0 for x1, 1 for x2);
* ``period`` (2,): the box lengths along x1 and x2 (the periodic repeat).

or a CSV with the columns ``yarn,axis,slice,x1,x2,x3`` (one row per point) and the period given
on the command line. Any segmentation that labels yarns can produce it.

Model. Every yarn is an interpolating periodic cubic spline spine through ``n_ctrl`` control
points equally spaced along its running axis (their two transverse coordinates free) and an
elliptic section with radii ``a``, ``b`` at ``n_stations`` stations, linear between them (2.1).

Fit. Least squares over all contour points of a yarn of the true in-plane distance of the point
to the model's section ellipse, after the Eq. 4 projection on the model spine (optimistix Newton,
differentiated implicitly): ``r = d(xi1, xi3; a(u), b(u))`` with ``u`` the projection of the
point and ``(xi1, xi3)`` its coordinates in the section plane. Solved with optimistix
Gauss-Newton, every yarn of a family at once (``jax.vmap`` over yarns). The initial guess
comes from per-slice ellipse fits (polygon centroid and second moments of each contour).

Synthetic data (:func:`synthetic_sections`): a known RVE (a preset's spines resampled as splines,
with radii varying along the yarns) voxelised slice by slice (the Eq. 5 test at the voxel
centres), every yarn's mask blurred and given grey-level noise, its boundary extracted as the 0.5
contour (``skimage.measure.find_contours``), and the contour points jittered by ``jitter``
voxels. Recovered radii and spines are compared with the truth at equal running coordinates.

Run ``python studies/fit_tomography.py`` (plain weave, about a minute) or
``python studies/fit_tomography.py --preset layer-to-layer --voxels-per-b 12`` (documented run).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import lineax as lx  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

import jaxweave as jw  # noqa: E402
from jaxweave.projection import local_coordinates, project  # noqa: E402
from jaxweave.rve import WIDTH_AXIS  # noqa: E402


# ------------------------------------------------------------------------------------------
# The model: spline spines and station radii, per family of equal running axis
# ------------------------------------------------------------------------------------------
@dataclass
class YarnModels:
    """Model parameters of the yarns that run along ``axis`` (a leading yarn axis on each array).

    Attributes:
        axis: running axis (0 or 1); the transverse in-plane axis is ``1 - axis``.
        period: the repeat length along ``axis``.
        ctrl: transverse coordinates (in-plane transverse, x3) of the control points, (n, n_ctrl, 2).
        a, b: radii at the stations, (n, n_stations).
        yarn: the global yarn labels, (n,).
    """

    axis: int
    period: float
    ctrl: np.ndarray
    a: np.ndarray
    b: np.ndarray
    yarn: np.ndarray


def _control_points(ctrl, axis: int, period):
    """(n_ctrl, 3) points: running coordinate ``i * period / n_ctrl``, the rest from ``ctrl``."""
    n_ctrl = ctrl.shape[0]
    run = jnp.arange(n_ctrl) * period / n_ctrl
    cols = [None, None, ctrl[:, 1]]
    cols[axis] = run
    cols[1 - axis] = ctrl[:, 0]
    return jnp.stack(cols, axis=-1)


def model_yarn(ctrl, a, b, axis: int, period) -> jw.Yarn:
    """One model yarn (jittable; differentiable in ``ctrl``, ``a``, ``b``)."""
    vec = [0.0, 0.0, 0.0]
    vec[axis] = period
    spine = jw.spline_spine(
        _control_points(ctrl, axis, period), jnp.asarray(vec), jnp.asarray(WIDTH_AXIS[axis]), axis=axis, monotone=True
    )
    n_st = a.shape[0]
    section = jw.EllipseSection(jnp.arange(n_st) / n_st, a, b)
    return jw.Yarn(spine, section)


def _running_to_u(yarn: jw.Yarn, s, n_dense: int = 2049):
    """Spine parameters ``u`` at running coordinates ``s`` (monotone spine; dense inversion)."""
    u = jnp.linspace(0.0, 1.0, n_dense)
    x = jax.vmap(yarn.spine.evaluate)(u)[:, yarn.spine.axis]
    return jnp.interp(s, x, u)


# ------------------------------------------------------------------------------------------
# Sections data: save / load
# ------------------------------------------------------------------------------------------
def save_sections(path: str, data: dict) -> None:
    """Write ``data`` (keys ``points``, ``yarn``, ``slice``, ``axis``, ``period``) as NPZ or CSV."""
    if path.endswith(".csv"):
        ax = np.asarray(data["axis"])[data["yarn"]]
        table = np.column_stack([data["yarn"], ax, data["slice"], data["points"]])
        np.savetxt(path, table, delimiter=",", header="yarn,axis,slice,x1,x2,x3", comments="",
                   fmt=["%d", "%d", "%d", "%.9g", "%.9g", "%.9g"])
    else:
        np.savez(path, **{k: np.asarray(data[k]) for k in ("points", "yarn", "slice", "axis", "period")})


def load_sections(path: str, period=None) -> dict:
    """Read a sections file, validated; ``period`` (L1, L2) is required for CSV."""
    if path.endswith(".csv"):
        if period is None:
            raise ValueError("period: a CSV sections file needs --period L1 L2")
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        if table.shape[1] != 6:
            raise ValueError(f"{path}: expected columns yarn,axis,slice,x1,x2,x3, got {table.shape[1]} columns")
        yarn = table[:, 0].astype(int)
        axis = np.zeros(yarn.max() + 1, dtype=int)
        axis[yarn] = table[:, 1].astype(int)
        data = {"points": table[:, 3:], "yarn": yarn, "slice": table[:, 2].astype(int), "axis": axis,
                "period": np.asarray(period, float)}
    else:
        with np.load(path) as z:
            missing = {"points", "yarn", "slice", "axis", "period"} - set(z.files)
            if missing:
                raise ValueError(f"{path}: missing arrays {sorted(missing)}")
            data = {k: z[k] for k in ("points", "yarn", "slice", "axis", "period")}
    _validate(data)
    return data


def _validate(data: dict) -> None:
    pts = np.asarray(data["points"], float)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError("points: expected finite coordinates of shape (N, 3)")
    yarn = np.asarray(data["yarn"])
    if yarn.shape != (len(pts),) or yarn.min() < 0:
        raise ValueError("yarn: expected one label >= 0 per point")
    axis = np.asarray(data["axis"])
    if len(axis) <= yarn.max() or not np.all(np.isin(axis, (0, 1))):
        raise ValueError("axis: expected 0 (runs along x1) or 1 (along x2) for every yarn label")
    period = np.asarray(data["period"], float)
    if period.shape != (2,) or not np.all(period > 0):
        raise ValueError(f"period: expected two lengths > 0, got {period.tolist()}")
    counts = np.bincount(yarn, minlength=len(axis))
    few = np.flatnonzero((counts > 0) & (counts < 50))
    if len(few):
        raise ValueError(f"yarn {int(few[0])}: only {int(counts[few[0]])} contour points; need at least 50")


# ------------------------------------------------------------------------------------------
# Initial guess: per-slice ellipse fits
# ------------------------------------------------------------------------------------------
def polygon_ellipse(t, z):
    """Centroid and axis-aligned radii of a closed contour (polygon area moments):
    ``a = 2 sqrt(I_tt / A)``, ``b = 2 sqrt(I_zz / A)`` as for an ellipse."""
    t1, z1 = np.roll(t, -1), np.roll(z, -1)
    cr = t * z1 - t1 * z
    area = cr.sum() / 2
    ct = ((t + t1) * cr).sum() / (6 * area)
    cz = ((z + z1) * cr).sum() / (6 * area)
    itt = ((t * t + t * t1 + t1 * t1) * cr).sum() / 12 - area * ct * ct
    izz = ((z * z + z * z1 + z1 * z1) * cr).sum() / 12 - area * cz * cz
    return ct, cz, 2 * np.sqrt(abs(itt / area)), 2 * np.sqrt(abs(izz / area))


def initial_guess(data: dict, n_ctrl: int, n_stations: int) -> list[YarnModels]:
    """Per family: control points and station radii interpolated from per-slice ellipse fits."""
    out = []
    for axis in (0, 1):
        labels = [k for k in np.unique(data["yarn"]) if data["axis"][k] == axis]
        if not labels:
            continue
        period = float(data["period"][axis])
        ctrl, aa, bb = [], [], []
        for k in labels:
            sel = data["yarn"] == k
            pts, sl = data["points"][sel], data["slice"][sel]
            rows = []
            for j in np.unique(sl):
                p = pts[sl == j]
                rows.append((np.mean(p[:, axis]) % period, *polygon_ellipse(p[:, 1 - axis], p[:, 2])))
            rows = np.array(sorted(rows))
            s = rows[:, 0]

            def interp(col, at, s=s, rows=rows):
                return np.interp(at, s, rows[:, col], period=period)

            at_c = np.arange(n_ctrl) * period / n_ctrl
            at_s = np.arange(n_stations) * period / n_stations
            ctrl.append(np.stack([interp(1, at_c), interp(2, at_c)], axis=-1))
            aa.append(interp(3, at_s))
            bb.append(interp(4, at_s))
        out.append(YarnModels(axis, period, np.array(ctrl), np.array(aa), np.array(bb), np.array(labels)))
    return out


# ------------------------------------------------------------------------------------------
# The fit
# ------------------------------------------------------------------------------------------
def _residuals(theta, args):
    """In-plane distances of one yarn's points to its model section (Eq. 4 projection)."""
    pts, weight, axis, period, n_ctrl = args
    ctrl = theta["ctrl"]
    yarn = model_yarn(ctrl, jnp.exp(theta["log_a"]), jnp.exp(theta["log_b"]), axis, period)

    def one(p):
        u, _ = project(yarn, p, far=None)
        x1, x3, a, b = local_coordinates(yarn, p, u)
        return jw.ellipse_signed_distance(x1, x3, a, b)

    return jax.vmap(one)(pts) * weight


def _pad_points(data: dict, labels, axis: int):
    """One (n_yarns, n_max, 3) array of points (padding repeats a point with weight 0), each yarn
    brought to the periodic image of its mean transverse coordinate."""
    groups = [data["points"][data["yarn"] == k] for k in labels]
    n_max = max(len(g) for g in groups)
    pts = np.zeros((len(groups), n_max, 3))
    w = np.zeros((len(groups), n_max))
    tr = 1 - axis
    period_t = float(data["period"][tr])
    for i, g in enumerate(groups):
        g = g.copy()
        ref = g[0, tr]
        g[:, tr] -= period_t * np.round((g[:, tr] - ref) / period_t)
        pts[i, : len(g)], pts[i, len(g) :] = g, g[0]
        w[i, : len(g)] = 1.0
    return pts, w


def fit_sections(data: dict, n_ctrl: int = 12, n_stations: int = 12, max_steps: int = 60, rtol: float = 1e-8):
    """Least-squares fit of every yarn; returns ``(models, info)`` with per-yarn RMS residuals."""
    _validate(data)
    guesses = initial_guess(data, n_ctrl, n_stations)
    # Gauss-Newton with a QR solve of each linearised problem. (optimistix's LevenbergMarquardt
    # stopped at its first step on this problem with a non-finite input to its linear solve,
    # while the Jacobians, forward and reverse, are finite; Gauss-Newton from the per-slice guess
    # converges in under ten steps.)
    solver = optx.GaussNewton(rtol=rtol, atol=rtol, linear_solver=lx.QR())
    models, info = [], {"rms_residual": {}, "steps": {}}
    for g in guesses:
        pts, w = _pad_points(data, g.yarn, g.axis)
        theta0 = {"ctrl": jnp.asarray(g.ctrl), "log_a": jnp.log(jnp.asarray(g.a)), "log_b": jnp.log(jnp.asarray(g.b))}

        @jax.jit
        def solve(theta0, pts, w, axis=g.axis, period=g.period):
            def one(th, p, ww):
                sol = optx.least_squares(
                    _residuals, solver, th, args=(p, ww, axis, period, n_ctrl), max_steps=max_steps, throw=False
                )
                r = _residuals(sol.value, (p, ww, axis, period, n_ctrl))
                return sol.value, jnp.sqrt(jnp.sum(r * r) / jnp.sum(ww)), sol.stats["num_steps"]

            return jax.vmap(one)(theta0, pts, w)

        theta, rms, steps = solve(theta0, jnp.asarray(pts), jnp.asarray(w))
        models.append(
            YarnModels(g.axis, g.period, np.asarray(theta["ctrl"]), np.exp(np.asarray(theta["log_a"])),
                       np.exp(np.asarray(theta["log_b"])), g.yarn)
        )
        for k, r, s in zip(g.yarn, np.asarray(rms), np.asarray(steps)):
            info["rms_residual"][int(k)] = float(r)
            info["steps"][int(k)] = int(s)
    return models, info


@jax.jit(static_argnums=(3, 4))
def _family_residuals(theta, pts, w, axis: int, period: float):
    n_ctrl = theta["ctrl"].shape[1]
    return jax.vmap(lambda th, p, ww: _residuals(th, (p, ww, axis, period, n_ctrl)))(theta, pts, w)


def point_residuals(models: list[YarnModels], data: dict) -> np.ndarray:
    """Signed in-plane distance of every data point to its fitted section (for residual maps)."""
    out = np.zeros(len(data["points"]))
    for m in models:
        pts, w = _pad_points(data, m.yarn, m.axis)
        theta = {"ctrl": jnp.asarray(m.ctrl), "log_a": jnp.log(jnp.asarray(m.a)), "log_b": jnp.log(jnp.asarray(m.b))}
        r = np.asarray(_family_residuals(theta, jnp.asarray(pts), jnp.asarray(w), m.axis, m.period))
        for i, k in enumerate(m.yarn):
            sel = np.flatnonzero(data["yarn"] == k)
            out[sel] = r[i, : len(sel)]
    return out


# ------------------------------------------------------------------------------------------
# Synthetic truth and tomography
# ------------------------------------------------------------------------------------------
def truth_models(weave: jw.Weave, n_ctrl: int = 12, n_stations: int = 12, amplitude: float = 0.08, seed: int = 0):
    """A known RVE in the model class: the nominal spines of ``weave`` resampled at the control
    points, radii varying as ``r0 (1 + amplitude sin(2 pi (s + phase)))`` with a random phase per
    yarn and radius."""
    rve = jw.build_rve(weave)
    rng = np.random.default_rng(seed)
    out = []
    for g in rve.groups:
        axis = 1 - g.transverse_axis
        period = float(rve.lengths[axis])
        ctrl, aa, bb = [], [], []
        for i in range(g.n):
            y = g.yarn(i)
            u = jnp.linspace(0.0, 1.0, 4097)
            xyz = np.asarray(jax.vmap(y.spine.evaluate)(u))
            run = xyz[:-1, axis]
            at = np.arange(n_ctrl) * period / n_ctrl
            ctrl.append(np.stack([np.interp(at, run, xyz[:-1, c], period=period) for c in (1 - axis, 2)], axis=-1))
            a0, b0 = float(y.section.a[0]), float(y.section.b[0])
            st = np.arange(n_stations) / n_stations
            pa, pb = rng.random(2)
            aa.append(a0 * (1 + amplitude * np.sin(2 * np.pi * (st + pa))))
            bb.append(b0 * (1 + amplitude * np.sin(2 * np.pi * (st + pb))))
        out.append(YarnModels(axis, period, np.array(ctrl), np.array(aa), np.array(bb), np.asarray(g.index)))
    box = (np.asarray(rve.lo), np.asarray(rve.hi))
    return out, box


def _batched_yarns(m: YarnModels):
    return jax.vmap(lambda c, a, b: model_yarn(c, a, b, m.axis, m.period))(
        jnp.asarray(m.ctrl), jnp.asarray(m.a), jnp.asarray(m.b)
    )


@jax.jit
def _measures(yarns, pts):
    """Eq. 5 radial measure of every point (n, P, 3) against its yarn (n batched)."""
    return jax.vmap(lambda y, p: jax.vmap(lambda q: jw.projection.radial_measure(y, q))(p))(yarns, pts)


def synthetic_sections(models: list[YarnModels], box, voxel: float, n_slices: int = 16, blur: float = 1.0,
                       grey_noise: float = 0.1, jitter: float = 1.0, seed: int = 0) -> dict:
    """Slices of the voxelised truth, segmented per yarn, as a sections dict (see the module doc).

    ``voxel`` is the pixel size; ``blur`` the Gaussian blur (voxels) of every yarn's mask; then
    grey-level noise of standard deviation ``grey_noise``; the 0.5 contour; points jittered by
    ``jitter`` voxels (standard deviation, in the slice plane)."""
    from scipy.ndimage import gaussian_filter
    from skimage.measure import find_contours

    rng = np.random.default_rng(seed)
    lo, hi = box
    pts_all, yarn_all, slice_all = [], [], []
    n_yarns = sum(len(m.yarn) for m in models)
    axis_of = np.zeros(n_yarns, dtype=int)
    for m in models:
        axis_of[m.yarn] = m.axis
        tr = 1 - m.axis
        half = 1.4 * float(max(m.a.max(), m.b.max()))
        n_t = int(np.ceil(2 * half / voxel))
        # The nominal box plus a margin: sections that grow past it must not touch the image edge.
        pad = 0.25 * float(m.b.max()) + 3 * voxel
        z = lo[2] - pad + voxel * (np.arange(int(np.ceil((hi[2] - lo[2] + 2 * pad) / voxel))) + 0.5)
        t_off = -half + voxel * (np.arange(n_t) + 0.5)
        s = (np.arange(n_slices) + 0.5) * m.period / n_slices
        refs = m.ctrl[:, :, 0].mean(axis=1)
        grid = np.zeros((len(m.yarn), n_slices, n_t, len(z), 3))
        grid[..., m.axis] = s[None, :, None, None]
        grid[..., tr] = refs[:, None, None, None] + t_off[None, None, :, None]
        grid[..., 2] = z[None, None, None, :]
        rho = np.asarray(_measures(_batched_yarns(m), jnp.asarray(grid.reshape(len(m.yarn), -1, 3))))
        rho = rho.reshape(len(m.yarn), n_slices, n_t, len(z))
        for i, k in enumerate(m.yarn):
            for j in range(n_slices):
                img = gaussian_filter((rho[i, j] <= 1.0).astype(float), blur)
                img += rng.normal(0.0, grey_noise, img.shape)
                contours = find_contours(img, 0.5)
                if not contours:
                    continue
                c = max(contours, key=len)[:-1]  # closed: the last point repeats the first
                tt = refs[i] + t_off[0] + voxel * c[:, 0]
                zz = z[0] + voxel * c[:, 1]
                p = np.zeros((len(c), 3))
                p[:, m.axis] = s[j]
                p[:, tr] = tt + rng.normal(0.0, jitter * voxel, len(c))
                p[:, 2] = zz + rng.normal(0.0, jitter * voxel, len(c))
                pts_all.append(p)
                yarn_all.append(np.full(len(c), k))
                slice_all.append(np.full(len(c), j))
    return {
        "points": np.concatenate(pts_all),
        "yarn": np.concatenate(yarn_all),
        "slice": np.concatenate(slice_all),
        "axis": axis_of,
        "period": np.array([box[1][0] - box[0][0], box[1][1] - box[0][1]]),
    }


@jax.jit(static_argnums=(4, 5))
def _at_running(ctrl, a, b, s, axis: int, period: float):
    """Spine points and radii of a model yarn at the running coordinates ``s``."""
    y = model_yarn(ctrl, a, b, axis, period)
    u = _running_to_u(y, s)
    ra, rb = jax.vmap(y.section.radii)(u)
    return jax.vmap(y.spine.evaluate)(u), ra, rb


def compare(fitted: list[YarnModels], truth: list[YarnModels], n_samples: int = 400) -> dict:
    """Errors of the fit against the truth at equal running coordinates, per yarn: RMS relative
    error of a and b, RMS and largest distance between the spines."""
    true_by_yarn = {int(k): (m, i) for m in truth for i, k in enumerate(m.yarn)}
    rows = {}
    for m in fitted:
        for i, k in enumerate(m.yarn):
            mt, it = true_by_yarn[int(k)]
            s = (np.arange(n_samples) + 0.5) * m.period / n_samples
            vals = [
                tuple(np.asarray(x) for x in _at_running(*(jnp.asarray(x[ii]) for x in (mm.ctrl, mm.a, mm.b)),
                                                          jnp.asarray(s), mm.axis, mm.period))
                for mm, ii in ((m, i), (mt, it))
            ]
            (pf, af, bf), (pt, at, bt) = vals
            d = np.linalg.norm(pf - pt, axis=1)
            rows[int(k)] = {
                "a_rms_rel": float(np.sqrt(np.mean(((af - at) / at) ** 2))),
                "b_rms_rel": float(np.sqrt(np.mean(((bf - bt) / bt) ** 2))),
                "spine_rms": float(np.sqrt(np.mean(d * d))),
                "spine_max": float(d.max()),
            }
    return rows


def residual_map(models, data, residuals, path: str, voxel: float) -> str:
    """PNG: per yarn, the fit residual (in voxels) against the running coordinate and the angle
    around the section."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = np.unique(data["yarn"])
    cols = min(4, len(labels))
    rows = int(np.ceil(len(labels) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False, constrained_layout=True)
    lim = max(1e-12, np.percentile(np.abs(residuals), 99) / voxel)
    for ax, k in zip(axes.ravel(), labels):
        sel = data["yarn"] == k
        axis = int(data["axis"][k])
        p, sl = data["points"][sel], data["slice"][sel]
        ang = np.zeros(len(p))
        for j in np.unique(sl):  # the angle around each slice's own contour centre
            q = p[sl == j]
            ang[sl == j] = np.degrees(np.arctan2(q[:, 2] - q[:, 2].mean(), q[:, 1 - axis] - q[:, 1 - axis].mean()))
        sc = ax.scatter(p[:, axis], ang, c=residuals[sel] / voxel, s=2, cmap="coolwarm", vmin=-lim, vmax=lim)
        ax.set_title(f"yarn {k} (along x{axis + 1})", fontsize=9)
        ax.set_xlabel(f"x{axis + 1}", fontsize=8)
        ax.set_ylabel("angle (deg)", fontsize=8)
    for ax in axes.ravel()[len(labels):]:
        ax.axis("off")
    fig.colorbar(sc, ax=axes, label="residual (voxels)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(preset: str = "plain", voxels_per_b: float = 10.0, n_slices: int = 16, jitter: float = 1.0,
        n_ctrl: int = 12, n_stations: int = 12, seed: int = 0, out_dir: str | None = None) -> dict:
    """The synthetic round trip: truth, tomography, fit, comparison (and files in ``out_dir``)."""
    weave = jw.preset(preset)
    t0 = time.perf_counter()
    truth, box = truth_models(weave, n_ctrl, n_stations, seed=seed)
    voxel = min(float(m.b.min()) for m in truth) / voxels_per_b
    data = synthetic_sections(truth, box, voxel, n_slices=n_slices, jitter=jitter, seed=seed)
    t1 = time.perf_counter()
    fitted, info = fit_sections(data, n_ctrl, n_stations)
    t2 = time.perf_counter()
    errors = compare(fitted, truth)
    res = point_residuals(fitted, data)
    worst = lambda key: max(e[key] for e in errors.values())  # noqa: E731
    out = {
        "preset": preset,
        "voxel": voxel,
        "n_points": int(len(data["points"])),
        "n_yarns": int(len(data["axis"])),
        "tomography_s": t1 - t0,
        "fit_s": t2 - t1,
        "gn_steps_max": max(info["steps"].values()),
        "rms_residual_voxels": float(np.sqrt(np.mean(res * res)) / voxel),
        "a_rms_rel_max": worst("a_rms_rel"),
        "b_rms_rel_max": worst("b_rms_rel"),
        "spine_rms_voxels_max": worst("spine_rms") / voxel,
        "spine_max_voxels": worst("spine_max") / voxel,
        "per_yarn": errors,
    }
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
        save_sections(os.path.join(out_dir, "sections.npz"), data)
        out["residual_map"] = residual_map(fitted, data, res, os.path.join(out_dir, "residuals.png"), voxel)
        with open(os.path.join(out_dir, "fit.json"), "w") as fh:
            json.dump(out, fh, indent=2)
    return out


def main(argv=None) -> int:
    from jaxweave._cache import enable_compilation_cache

    enable_compilation_cache()  # the persistent compilation cache (jaxweave._cache)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sections", help="fit this sections file (NPZ or CSV) instead of the synthetic case")
    ap.add_argument("--period", type=float, nargs=2, help="box lengths L1 L2 (CSV input)")
    ap.add_argument("--preset", default="plain", help="synthetic case: the truth's weave")
    ap.add_argument("--voxels-per-b", type=float, default=10.0, help="synthetic: smallest half-height in voxels")
    ap.add_argument("--slices", type=int, default=16, help="synthetic: slices per yarn")
    ap.add_argument("--jitter", type=float, default=1.0, help="synthetic: contour noise, voxels")
    ap.add_argument("--n-ctrl", type=int, default=12)
    ap.add_argument("--n-stations", type=int, default=12)
    ap.add_argument("--out", help="folder for sections.npz, fit.json and residuals.png")
    args = ap.parse_args(argv)
    try:
        if args.sections:
            data = load_sections(args.sections, args.period)
            models, info = fit_sections(data, args.n_ctrl, args.n_stations)
            for m in models:
                for i, k in enumerate(m.yarn):
                    print(f"yarn {k}: a {m.a[i].min():.4g}..{m.a[i].max():.4g}, "
                          f"b {m.b[i].min():.4g}..{m.b[i].max():.4g}, rms residual {info['rms_residual'][int(k)]:.3g}")
            return 0
        out = run(args.preset, args.voxels_per_b, args.slices, args.jitter, args.n_ctrl, args.n_stations,
                  out_dir=args.out)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{out['preset']}: {out['n_yarns']} yarns, {out['n_points']} contour points, voxel {out['voxel']:.4g}; "
          f"tomography {out['tomography_s']:.1f} s, fit {out['fit_s']:.1f} s "
          f"({out['gn_steps_max']} Gauss-Newton steps at most)")
    print(f"worst yarn: a {100 * out['a_rms_rel_max']:.2f}% RMS, b {100 * out['b_rms_rel_max']:.2f}% RMS, "
          f"spine {out['spine_rms_voxels_max']:.2f} voxel RMS ({out['spine_max_voxels']:.2f} max); "
          f"residual {out['rms_residual_voxels']:.2f} voxel RMS")
    return 0


if __name__ == "__main__":
    sys.exit(main())
