"""TexGen's half of ``compare_texgen.py``, run by a Python that has ``pytexgen`` (TexGen's own
bindings, GPL, never imported by jaxweave). It does not import jaxweave or jax.

    PYTHON benchmarks/texgen_side.py build WEAVE DIR          -> DIR/WEAVE.tg3, JSON on stdout
    PYTHON benchmarks/texgen_side.py tetgen WEAVE DIR SEED    -> DIR/WEAVE_tet.vtu, JSON on stdout
    PYTHON benchmarks/texgen_side.py load FILE.tg3            -> TexGen's yarn count and VF, JSON

The weaves are TexGen's own textile classes at dimensions close to jaxweave's presets of the
same name (yarns 0.8 x 0.2 at spacing 1, binders 0.4 x 0.1; TexGen's power-ellipse sections, its
default). TexGen names the yarns along x "warp" and "binder" and those along y "weft"; jaxweave's
presets run their binders along x2 instead, so the two tools' models are the same weave turned
by 90 degrees, not the same numbers. What both tools measure on the *same* geometry comes from
jaxweave reading the .tg3 written here.
"""

import contextlib
import json
import os
import sys
import time


def _quiet():
    """TexGen's C++ core prints to fd 1 and 2: send both to /dev/null while it runs, so that the
    JSON line is the only thing on stdout."""
    saved = os.dup(1), os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)

    @contextlib.contextmanager
    def cm():
        sys.stdout.flush()
        os.dup2(null, 1)
        os.dup2(null, 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)

    return cm()


def _stacks(w, *layers):
    """Warp and binder stacks alternating (set before the layers, which use the ratio), the
    layers, and jaxweave's preset sizes: yarns 0.8 wide (0.2 high, given to the class), binders
    0.4 x 0.1."""
    w.SetWarpRatio(1)
    w.SetBinderRatio(1)
    w.SetupLayers(*layers)
    w.SetWarpYarnWidths(0.8)
    w.SetYYarnWidths(0.8)
    w.SetBinderYarnWidths(0.4)
    w.SetBinderYarnHeights(0.1)


def _layer_to_layer_32(tg):
    """8 stacks along x (warp, binder alternately: 3 warp layers between 4 weft layers), 4 wefts;
    each binder walks 0, 1, 2, 1 layers down, neighbouring binders half a period apart."""
    w = tg.CTextileLayerToLayer(8, 4, 1.0, 1.0, 0.2, 0.2, 1)
    _stacks(w, 3, 4, 1)
    walk = ([0, 1, 2, 1], [2, 1, 0, 1])
    for b, y in enumerate(range(1, 8, 2)):
        for x in range(4):
            w.SetBinderPosition(x, y, walk[b % 2][x])
    return w


def _orthogonal(tg):
    """4 stacks along x (warp, binder alternately), 2 wefts per layer; the binders pass over the
    top at one weft column and under the bottom at the other, neighbours in opposition."""
    w = tg.CTextileOrthogonal(4, 2, 1.0, 1.0, 0.2, 0.2, False)
    _stacks(w, 3, 4)
    w.SwapBinderPosition(1, 1)
    w.SwapBinderPosition(0, 3)
    return w


def _angle_interlock(tg):
    """4 stacks along x (2 warp layers, binder alternately), 6 wefts per layer in 3 layers; the
    binders cross the thickness diagonally, neighbours half a period apart."""
    w = tg.CTextileAngleInterlock(4, 6, 1.0, 1.0, 0.2, 0.2)
    _stacks(w, 2, 3)
    w.SetBinderYarnPositions(0, 1)
    w.SetBinderYarnPositions(3, 3)
    return w


def _plain(tg, refine=False):
    """TexGen's tutorial plain weave, ``CTextileWeave2D(2, 2, 1, 0.2)`` (refined: TexGen's own
    interference correction of its sections)."""
    w = tg.CTextileWeave2D(2, 2, 1.0, 0.2, refine)
    w.SwapPosition(0, 1)
    w.SwapPosition(1, 0)
    return w


def _twill(tg):
    """A 3 x 3 twill, spacing 1, thickness 0.2."""
    w = tg.CTextileWeave2D(3, 3, 1.0, 0.2, False)
    for i in range(3):
        w.SwapPosition(i, i)
    return w


def _plain_with(tg, section):
    """The tutorial plain weave's yarns in a plain ``CTextile`` with another constant section."""
    w = _plain(tg)
    w.AssignDefaultDomain()
    out = tg.CTextile()
    for i in range(w.GetNumYarns()):
        yarn = tg.CYarn(w.GetYarn(i))
        yarn.AssignSection(tg.CYarnSectionConstant(section))
        out.AddYarn(yarn)
    out.AssignDomain(w.GetDomain())
    return out


WEAVES = {
    "layer-to-layer-32": _layer_to_layer_32, "orthogonal": _orthogonal, "angle-interlock": _angle_interlock,
    "plain": _plain, "plain-refine": lambda tg: _plain(tg, True), "twill": _twill,
    "plain-lenticular": lambda tg: _plain_with(tg, tg.CSectionLenticular(1.0, 0.1)),
    "plain-rotated": lambda tg: _plain_with(tg, tg.CSectionRotated(tg.CSectionEllipse(1.0, 0.1), 0.05)),
    # A lenticular upper half over an elliptic lower half (TexGen's two-piece CSectionHybrid).
    "plain-hybrid": lambda tg: _plain_with(tg, tg.CSectionHybrid(tg.CSectionLenticular(1.0, 0.1),
                                                                 tg.CSectionEllipse(1.0, 0.1))),
}


def _textile(tg, name):
    weave = WEAVES[name](tg)
    if hasattr(weave, "AssignDefaultDomain"):  # a textile class; a plain CTextile has its domain
        weave.AssignDefaultDomain()
    tg.AddTextile(name, weave)
    textile = tg.GetTextile(name)
    textile.GetNumYarns()  # builds the yarns (TexGen builds lazily)
    return textile


def build(name: str, out_dir: str) -> dict:
    import pytexgen as tg

    with _quiet():
        t = time.perf_counter()
        textile = _textile(tg, name)
        n_yarns = textile.GetNumYarns()
        surface = tg.CMesh()
        textile.AddSurfaceToMesh(surface, True)  # TexGen builds its yarn surfaces on first use
        build_s = time.perf_counter() - t
        depth, owner = tg.FloatVector(), tg.IntVector()
        t = time.perf_counter()
        textile.DetectInterference(depth, owner, True)
        interference_s = time.perf_counter() - t
        t = time.perf_counter()
        vf = textile.GetDomainVolumeFraction()  # no fibre data given: TexGen takes Vf = 1, so this is the yarn VF
        vf_s = time.perf_counter() - t
        path = os.path.join(out_dir, f"{name}.tg3")
        tg.SaveToXML(path, name, tg.OUTPUT_STANDARD)
    depths = [-float(d) for d in depth]
    return {
        "texgen": tg.__version__, "n_yarns": n_yarns, "build_s": build_s, "surface_nodes": surface.GetNumNodes(),
        "interference_points": len(depths),
        "max_depth": max(depths, default=0.0), "interference_s": interference_s, "yarn_volume_fraction": vf,
        "volume_fraction_s": vf_s, "tg3": path,
    }


def tetgen(name: str, out_dir: str, seed: float, switches: str = "pq1.414A") -> dict:
    """TexGen's TetGen route on its own yarn surfaces and domain: ``switches`` are TetGen's
    (PLC, quality bound 1.414 on the radius-edge ratio, region attributes)."""
    import pytexgen as tg

    path = os.path.join(out_dir, f"{name}_tet.vtu")
    with _quiet():
        textile = _textile(tg, name)
        t = time.perf_counter()
        tg.CTetgenMesh(seed).SaveTetgenMesh(textile, path, switches, False, tg.VTU_EXPORT)
        mesh_s = time.perf_counter() - t
    return {"mesh_s": mesh_s, "vtu": path if os.path.exists(path) else None, "switches": switches, "seed": seed}


def load(path: str) -> dict:
    """Load a ``.tg3`` (one written by ``jaxweave export-texgen``) in TexGen: its yarn count and
    the yarn volume fraction TexGen computes in its domain."""
    import re

    import pytexgen as tg

    with open(path) as fh:
        name = re.search(r'<Textile [^>]*name="([^"]+)"', fh.read()).group(1)
    with _quiet():
        t = time.perf_counter()
        tg.ReadFromXML(path)
        textile = tg.GetTextile(name)
        n_yarns = textile.GetNumYarns()
        load_s = time.perf_counter() - t
        t = time.perf_counter()
        vf = textile.GetDomainVolumeFraction()
        vf_s = time.perf_counter() - t
    return {"texgen": tg.__version__, "textile": name, "n_yarns": n_yarns, "load_s": load_s,
            "yarn_volume_fraction": vf, "volume_fraction_s": vf_s}


if __name__ == "__main__":
    if sys.argv[1] == "load":
        print(json.dumps(load(sys.argv[2])))
        sys.exit(0)
    what, weave, folder = sys.argv[1:4]
    os.makedirs(folder, exist_ok=True)
    result = build(weave, folder) if what == "build" else tetgen(weave, folder, float(sys.argv[4]))
    print(json.dumps(result))
