"""Regenerate docs/presets/*_surfaces.png: python docs/make_surface_pictures.py [PRESET ...]
(from the repo root; default plain and layer-to-layer-32, plain trimmed in x3 through its
crossings, ``plain_trimmed_surfaces.png``, and plain in a box periodic in x3,
``plain_periodic_x3_surfaces.png``)."""

import sys

import jax

jax.config.update("jax_enable_x64", True)
import jaxweave as jw  # noqa: E402
from jaxweave.mesh.surface import build_surfaces  # noqa: E402
from jaxweave.plot import render_surfaces  # noqa: E402

# picture name: preset, trim planes in x3, periodic in x3
TRIMMED = {"plain_trimmed": ("plain", (-0.05, 0.05), False), "plain_periodic_x3": ("plain", (-0.05, 0.49), True)}

for name in sys.argv[1:] or ["plain", "layer-to-layer-32", "plain_trimmed", "plain_periodic_x3"]:
    preset, trim, periodic = TRIMMED.get(name, (name, None, False))
    rve = jw.inflate_until_contact(jw.build_rve(jw.preset(preset), trim_x3=trim, periodic_x3=periodic)).rve
    s = build_surfaces(rve)
    busiest = max(s.forests, key=lambda f: f.n_contact_leaves)
    title = f"{preset}, trimmed in x3 at {trim[0]:g} and {trim[1]:g}" if trim else preset
    if periodic:
        title += " (periodic in x3)"
    render_surfaces(s, busiest, f"docs/presets/{name}_surfaces.png", title=f"{title}: surface stage", dpi=80)
    print(name, len(s.triangles), "triangles")
