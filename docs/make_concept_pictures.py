"""Regenerate the pictures of docs/concepts.md: python docs/make_concept_pictures.py (repo root)."""

import dataclasses
import os

import jax

jax.config.update("jax_enable_x64", True)
import jaxweave as jw  # noqa: E402
from jaxweave.plot import render_coding, render_rve, render_sections, render_yarns  # noqa: E402

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "concepts")
os.makedirs(OUT, exist_ok=True)

weave = jw.preset("layer-to-layer")
rve = jw.build_rve(weave)
render_coding(weave, os.path.join(OUT, "coding.png"), dpi=80)
render_rve(rve, os.path.join(OUT, "rve.png"), title="layer-to-layer: centre lines, a section, top view", dpi=70)
render_sections(rve, os.path.join(OUT, "sections.png"), title="layer-to-layer: yarns and resin", dpi=80)

profiled = dataclasses.replace(weave, profiles={"binder": {"u": [0.0, 0.25, 0.5, 0.75], "width": [1.0] * 4,
                                                           "height": [1.0, 0.6, 1.0, 0.6]}})
render_sections(jw.build_rve(profiled), os.path.join(OUT, "profile_sections.png"),
                title="binder height profile 1, 0.6, 1, 0.6 at u = 0, 1/4, 1/2, 3/4", dpi=80)

plain = jw.preset("plain")
spline = jw.build_rve(plain, path="spline")
render_yarns(spline, os.path.join(OUT, "spline_nominal.png"), title="plain, spline paths: nominal (interpenetrating)",
             dpi=70)
res = jw.inflate_until_contact(spline)
render_yarns(res.rve, os.path.join(OUT, "spline_contact_free.png"), tol=2 * res.offset, dpi=70,
             title=f"contact-free (shrink threshold {res.threshold:.2f}, offset {res.offset:.2g})")
balanced = jw.inflate_until_contact(jw.build_rve(dataclasses.replace(plain, crimp="both")))
render_sections(balanced.rve, os.path.join(OUT, "crimp_both_sections.png"), dpi=80,
                title='plain, crimp = "both", contact-free: a weft plane and a warp plane')
for name in sorted(os.listdir(OUT)):
    os.chmod(os.path.join(OUT, name), 0o644)
    print(os.path.join(OUT, name))
