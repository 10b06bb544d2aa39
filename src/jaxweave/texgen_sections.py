"""TexGen's section shapes (``<Section type=...>`` of a ``.tg3``) as jaxweave sections: an ellipse
``(a, b)``, optionally deformed by a radial scale field ``r(theta)`` on ``n_theta`` uniform angles
(:class:`jaxweave.EllipseSection`).

* ``CSectionEllipse``: exact (``a``, ``b`` half the ``Width`` and ``Height``).
* ``CSectionPowerEllipse``: the ellipse of its width and height with TexGen's power-ellipse
  contour as the scale field, exact at the field's angles.
* ``CSectionPolygon``, ``CSectionRectangle`` (their vertices), ``CSectionLenticular`` (its two
  circular arcs, sampled finely), and ``CSectionRotated`` / ``CSectionScaled`` of any of them
  (TexGen's rotation and scaling of the contour's points), ``CSectionHybrid`` (pieces of curved
  sections between its divisions of TexGen's parameter): the contour, star-shaped about the
  node, as a scale field on the ellipse of its half-extents (:func:`polygon_scale`), whose
  largest distance to the contour is appended to ``errors`` (``read_texgen`` reports it).
"""

from __future__ import annotations

import numpy as np

__all__ = ["power_ellipse_scale", "polygon_scale", "section_shape", "section_contour"]

#: Points on a curved contour (lenticular arcs, ellipses inside a rotated or scaled section).
N_FINE = 4096


def _vec(text, where: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in str(text).replace(",", " ").split()])
    except ValueError:
        raise ValueError(f"{where}: expected three numbers 'x, y, z', got {text!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: expected three finite numbers 'x, y, z', got {text!r}")
    return v


def _xy(text, where: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in str(text).replace(",", " ").split()])
    except ValueError:
        v = np.zeros(0)
    if v.shape != (2,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: expected two finite numbers 'x, y', got {text!r}")
    return v


def _num(el, name: str, where: str, default=None) -> float:
    raw = el.get(name)
    if raw is None:
        if default is None:
            raise ValueError(f"{where}: missing attribute {name}")
        return default
    try:
        v = float(raw)
    except ValueError:
        raise ValueError(f"{where}.{name}: expected a number, got {raw!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{where}.{name}: expected a finite number, got {raw!r}")
    return v


def power_ellipse_scale(a: float, b: float, power: float, x_offset: float, n_theta: int, n_fine: int = 4096):
    """Radial scale ``r(theta)`` on ``n_theta`` uniform angles such that ``r (a cos, b sin)``
    traces TexGen's power ellipse of half-width ``a``, half-height ``b`` (``x_offset`` shifts the
    widest point as TexGen does); 1 everywhere for ``power = 1, x_offset = 0``."""
    t = np.arange(n_fine) / n_fine * 2 * np.pi
    c, s = np.cos(t), np.sin(t)
    right = (c >= 0)
    x = np.where(right, (a - x_offset) * c, (a + x_offset) * c) + x_offset
    y = b * np.sign(s) * np.abs(s) ** power
    theta = np.mod(np.arctan2(y / b, x / a), 2 * np.pi)
    rho = np.hypot(x / a, y / b)
    order = np.argsort(theta)
    grid = np.arange(n_theta) / n_theta * 2 * np.pi
    return np.interp(grid, theta[order], rho[order], period=2 * np.pi)


def _polygon_radius(q: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Distance from the origin to the closed polygon ``q`` (P, 2; counter-clockwise, star-shaped
    about the origin) along the rays at angles ``theta``."""
    phi = np.arctan2(q[:, 1], q[:, 0])
    start = int(np.argmin(phi))
    q, phi = np.roll(q, -start, axis=0), np.roll(phi, -start)
    t = np.mod(theta - phi[0], 2 * np.pi) + phi[0]
    i = np.searchsorted(phi, t, side="right") - 1
    p0, p1 = q[i], q[(i + 1) % len(q)]
    d = np.stack([np.cos(t), np.sin(t)], axis=1)
    edge = p1 - p0
    return (p0[:, 0] * p1[:, 1] - p0[:, 1] * p1[:, 0]) / (d[:, 0] * edge[:, 1] - d[:, 1] * edge[:, 0])


def polygon_scale(points, n_theta: int, n_check: int = 16):
    """``(a, b, scale (n_theta,), error)`` of a ``CSectionPolygon``'s points (P, 2) in TexGen's
    section coordinates (x along the section's side, jaxweave's ``e1``; y up, ``e3``): ``a``, ``b``
    the half-extents, ``scale`` the polygon's radius over the ellipse ``(a cos, b sin)`` at
    ``n_theta`` uniform angles (what :class:`jaxweave.EllipseSection` interpolates linearly), and
    ``error`` the largest distance between that contour and the polygon, over ``n_check`` points
    per angle step. A ``ValueError`` when the polygon does not wind once around its node."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"expected at least 3 finite points 'x, y', got {len(pts)}")
    a, b = float(np.max(np.abs(pts[:, 0]))), float(np.max(np.abs(pts[:, 1])))
    if not (a > 0 and b > 0):
        raise ValueError("the polygon has no width or no height")
    q = pts / [a, b]
    turn = np.diff(np.unwrap(np.arctan2(q[:, 1], q[:, 0])))
    if np.all(turn < 0):
        q, turn = q[::-1], -turn[::-1]
    closing = np.mod(np.arctan2(q[0, 1], q[0, 0]) - np.arctan2(q[-1, 1], q[-1, 0]), 2 * np.pi)
    if not (np.all(turn > 0) and abs(turn.sum() + closing - 2 * np.pi) < 1e-9 and closing > 0):
        raise ValueError("the polygon is not star-shaped about the yarn's centre line (every point must be seen "
                         "from the node, turning one way once around it)")
    grid = np.arange(n_theta) * (2 * np.pi / n_theta)
    scale = _polygon_radius(q, grid)
    fine = np.arange(n_theta * n_check) * (2 * np.pi / (n_theta * n_check))
    exact = _polygon_radius(q, fine)
    linear = np.interp(fine, np.append(grid, 2 * np.pi), np.append(scale, scale[0]))
    error = float(np.max(np.abs(linear - exact) * np.hypot(a * np.cos(fine), b * np.sin(fine))))
    return a, b, scale, error


def _positive(el, names, where: str) -> list:
    vals = [_num(el, n, where) for n in names]
    for n, v in zip(names, vals):
        if not v > 0:
            raise ValueError(f"{where}.{n}: must be > 0, got {v}")
    return vals


def _lenticular(w: float, h: float, distortion: float, t: np.ndarray) -> np.ndarray:
    """TexGen's lenticular contour at its parameters ``t`` in [0, 1): two circular arcs through the
    width's ends, the upper of height ``h - 2 d``, the lower ``h + 2 d`` (``d`` its distortion),
    a flat side where that height is 0."""
    out = np.zeros((len(t), 2))
    for upper in (True, False):
        sel = t < 0.5 if upper else t >= 0.5
        hh = h - 2 * distortion if upper else h + 2 * distortion
        tt = t[sel]
        if abs(hh) < 1e-9:
            x = 0.5 * w - 2 * tt * w if upper else 0.5 * w - 2 * (1 - tt) * w
            out[sel] = np.stack([x, np.full_like(tt, 0.5 * h if upper else -0.5 * h)], axis=1)
            continue
        radius = (w * w + hh * hh) / (4 * hh)
        offset = radius - 0.5 * h
        top = np.arcsin(0.5 * w / radius)
        ang = (1 - 4 * tt) * top if upper else (-3 + 4 * tt) * top
        y = radius * np.cos(ang) - offset
        out[sel] = np.stack([radius * np.sin(ang), y if upper else -y], axis=1)
    return out


def _lenticular_size(el, where: str) -> tuple:
    """``(width, height, distortion)`` of a ``CSectionLenticular``, in either of TexGen's forms."""
    if el.get("Radius") is not None and el.get("Offset") is not None:  # TexGen's older form
        r, off = _num(el, "Radius", where), _num(el, "Offset", where)
        if not r > abs(off):
            raise ValueError(f"{where}: Radius must exceed |Offset|, got {r}, {off}")
        return 2 * np.sqrt(r * r - off * off), 2 * (r - off), 0.0
    w, h = _positive(el, ("Width", "Height"), where)
    d = _num(el, "Distortion", where, 0.0)
    if not abs(d) < h / 2:
        raise ValueError(f"{where}.Distortion: must lie within half the height {h / 2}, got {d}")
    return w, h, d


def _power_ellipse_size(el, where: str) -> tuple:
    w, h = _positive(el, ("Width", "Height"), where)
    p, off = _num(el, "Power", where, 1.0), _num(el, "XOffset", where, 0.0)
    if not p > 0:
        raise ValueError(f"{where}.Power: must be > 0, got {p}")
    if not abs(off) < w / 2:
        raise ValueError(f"{where}.XOffset: must lie within the half-width {w / 2}, got {off}")
    return w, h, p, off


def _inner(el, where: str):
    inner = el.find("Section")
    if inner is None:
        raise ValueError(f"{where}: {el.get('type')} without its Section")
    return inner


def _transformed(el, pts: np.ndarray, where: str) -> np.ndarray:
    """The points (P, 2) of a ``CSectionRotated``'s or ``CSectionScaled``'s inner section, turned
    by its ``Angle`` or scaled by its ``Scale`` as TexGen does."""
    if el.get("type") == "CSectionScaled":
        scale = _xy(el.get("Scale"), f"{where}.Scale")
        if not np.all(scale > 0):
            raise ValueError(f"{where}.Scale: must be > 0 in x and y, got {scale.tolist()}")
        return pts * scale
    ang = _num(el, "Angle", where)
    c, s = np.cos(ang), np.sin(ang)
    return np.stack([pts[:, 0] * c - pts[:, 1] * s, pts[:, 0] * s + pts[:, 1] * c], axis=1)


def _points_at(el, t: np.ndarray, where: str) -> np.ndarray:
    """TexGen's ``GetPoint(t)`` of a curved section (and of rotated, scaled and hybrid ones of
    them) at its parameters ``t`` in [0, 1): the points (len(t), 2)."""
    kind = el.get("type")
    c, s = np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)
    if kind == "CSectionEllipse":
        w, h = _positive(el, ("Width", "Height"), where)
        return np.stack([w / 2 * c, h / 2 * s], axis=1)
    if kind == "CSectionPowerEllipse":
        w, h, p, off = _power_ellipse_size(el, where)
        x = np.where((t <= 0.25) | (t >= 0.75), (w / 2 - off) * c, (w / 2 + off) * c) + off
        return np.stack([x, h / 2 * np.sign(s) * np.abs(s) ** p], axis=1)
    if kind == "CSectionLenticular":
        return _lenticular(*_lenticular_size(el, where), t)
    if kind in ("CSectionRotated", "CSectionScaled"):
        return _transformed(el, _points_at(_inner(el, where), t, f"{where}.Section"), where)
    if kind == "CSectionHybrid":
        return _hybrid_points(el, t, where)
    raise ValueError(f"{where}: a {kind} inside a CSectionHybrid is not supported (ellipse, power ellipse, "
                     "lenticular, and rotated, scaled or hybrid ones of them are)")


def _hybrid_points(el, t: np.ndarray, where: str) -> np.ndarray:
    """A ``CSectionHybrid``: its sections, each over the parameters between two of its sorted
    ``Division`` values (the last one also before the first division), each taken at the same
    ``t`` (a rotated one at ``t`` less its angle, as TexGen's ``GetPoint`` does)."""
    try:
        divisions = np.sort([float(d.get("Value", "0")) for d in el.findall("Division")])
    except ValueError:
        raise ValueError(f"{where}.Division: expected numbers in [0, 1]") from None
    pieces = el.findall("Section")
    if not pieces or len(pieces) != max(len(divisions), 1):
        raise ValueError(f"{where}: a CSectionHybrid needs one Section per Division, got {len(pieces)} "
                         f"and {len(divisions)}")
    piece = np.searchsorted(divisions, t, side="left") - 1  # the last division strictly below t
    piece = np.where(piece < 0, len(pieces) - 1, piece)
    out = np.zeros((len(t), 2))
    for k, sub in enumerate(pieces):
        sel = piece == k
        tt = t[sel]
        if sub.get("type") == "CSectionRotated":
            tt = np.mod(tt - _num(sub, "Angle", f"{where}.Section[{k}]") / (2 * np.pi), 1.0)
        out[sel] = _points_at(sub, tt, f"{where}.Section[{k}]")
    return out


def section_contour(el, where: str) -> np.ndarray:
    """The contour of a ``<Section>`` as points (P, 2) in TexGen's section coordinates: a
    polygon's or a rectangle's vertices, a curved contour at :data:`N_FINE` of TexGen's parameters."""
    kind = el.get("type")
    t = np.arange(N_FINE) / N_FINE
    if kind == "CSectionPolygon":
        return np.array([_xy(p.get("value"), f"{where}.PolygonPoint[{i}]")
                         for i, p in enumerate(el.findall("PolygonPoint"))]).reshape(-1, 2)
    if kind == "CSectionRectangle":
        w, h = _positive(el, ("Width", "Height"), where)
        return np.array([(w, 0), (w, h), (0, h), (-w, h), (-w, 0), (-w, -h), (0, -h), (w, -h)]) / 2
    if kind in ("CSectionEllipse", "CSectionPowerEllipse", "CSectionLenticular", "CSectionHybrid"):
        return _points_at(el, t, where)
    if kind in ("CSectionRotated", "CSectionScaled"):
        return _transformed(el, section_contour(_inner(el, where), f"{where}.Section"), where)
    raise ValueError(f"{where}: section type {kind!r} is not supported ({', '.join(SUPPORTED)})")


SUPPORTED = ("CSectionEllipse", "CSectionPowerEllipse", "CSectionPolygon", "CSectionRectangle",
             "CSectionLenticular", "CSectionRotated", "CSectionScaled", "CSectionHybrid")


def section_shape(el, where: str, n_theta: int, errors: list | None = None):
    """``(a, b, scale (n_theta,) or None)`` of one ``<Section>`` (see the module doc); the
    sampling error of a contour made a scale field is appended to ``errors``."""
    kind = el.get("type")
    if kind == "CSectionEllipse":
        w, h = _positive(el, ("Width", "Height"), where)
        return w / 2, h / 2, None
    if kind == "CSectionPowerEllipse":
        w, h, p, off = _power_ellipse_size(el, where)
        scale = None if (p == 1.0 and off == 0.0) else power_ellipse_scale(w / 2, h / 2, p, off, n_theta)
        return w / 2, h / 2, scale
    pts = section_contour(el, where)
    try:
        a, b, scale, error = polygon_scale(pts, n_theta)
    except ValueError as err:
        raise ValueError(f"{where} ({kind}): {err}") from None
    if errors is not None:
        errors.append(error)
    return a, b, scale
