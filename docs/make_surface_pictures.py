"""Regenerate docs/presets/*_surfaces.png: python docs/make_surface_pictures.py [PRESET ...]
(from the repo root; default plain and layer-to-layer-32, and plain trimmed in x3 through its
crossings, ``plain_trimmed_surfaces.png``)."""

import sys

import jax

jax.config.update("jax_enable_x64", True)
import jaxweave as jw  # noqa: E402
from jaxweave.mesh.surface import build_surfaces  # noqa: E402
from jaxweave.plot import render_surfaces  # noqa: E402

TRIMMED = {"plain_trimmed": ("plain", (-0.05, 0.05))}  # picture name: preset, trim planes in x3

for name in sys.argv[1:] or ["plain", "layer-to-layer-32", "plain_trimmed"]:
    preset, trim = TRIMMED.get(name, (name, None))
    rve = jw.inflate_until_contact(jw.build_rve(jw.preset(preset), trim_x3=trim)).rve
    s = build_surfaces(rve)
    busiest = max(s.forests, key=lambda f: f.n_contact_leaves)
    title = f"{preset}, trimmed in x3 at {trim[0]:g} and {trim[1]:g}" if trim else preset
    render_surfaces(s, busiest, f"docs/presets/{name}_surfaces.png", title=f"{title}: surface stage", dpi=80)
    print(name, len(s.triangles), "triangles")
