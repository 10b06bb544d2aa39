"""Regenerate docs/presets/*_surfaces.png: python docs/make_surface_pictures.py [PRESET ...]
(from the repo root; default plain and layer-to-layer-32)."""

import sys

import jax

jax.config.update("jax_enable_x64", True)
import jaxweave as jw  # noqa: E402
from jaxweave.mesh.surface import build_surfaces  # noqa: E402
from jaxweave.plot import render_surfaces  # noqa: E402

for name in sys.argv[1:] or ["plain", "layer-to-layer-32"]:
    rve = jw.inflate_until_contact(jw.build_rve(jw.preset(name))).rve
    s = build_surfaces(rve)
    busiest = max(s.forests, key=lambda f: f.n_contact_leaves)
    render_surfaces(s, busiest, f"docs/presets/{name}_surfaces.png", title=f"{name}: surface stage", dpi=80)
    print(name, len(s.triangles), "triangles")
