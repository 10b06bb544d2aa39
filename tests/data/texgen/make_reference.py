"""Writes the TexGen reference data of tests/test_texgen_paths.py: models written by TexGen and
the slave nodes TexGen evaluates along each yarn's path (segment index, local parameter t and
position), so that jaxweave's reading of a ``.tg3`` is checked against TexGen's own curves.

Run with a Python that has pytexgen (GPL; never a jaxweave dependency), from this folder:

    /path/to/texgen-venv/bin/python make_reference.py

It rewrites ``*.tg3`` (except ``orthogonal.tg3``, whose slave nodes are read back from the file)
and ``slave_nodes.json``. TexGen version and models are recorded in the JSON."""

import json
import os
import re
import sys

import pytexgen as tg

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "..", "benchmarks"))
import texgen_side  # noqa: E402  (the benchmark's TexGen models)


def plain_weave():
    """The first model of TexGen's tutorials: a 2 x 2 plain weave, spacing 1, thickness 0.2."""
    w = tg.CTextileWeave2D(2, 2, 1.0, 0.2, False)
    w.SwapPosition(0, 1)
    w.SwapPosition(1, 0)
    return w


def plain_weave_cubic():
    """The same weave with TexGen's cubic interpolation on every yarn."""
    return plain_weave()


def twill_weave():
    """A 3 x 3 twill (three master nodes per period)."""
    w = tg.CTextileWeave2D(3, 3, 1.0, 0.2, False)
    for i in range(3):
        w.SwapPosition(i, i)
    return w


def layer_to_layer():
    """TexGen's layer-to-layer-32 of benchmarks/compare_texgen.py (binders of many nodes)."""
    return texgen_side.WEAVES["layer-to-layer-32"](tg)


MODELS = {"plain_weave": plain_weave, "plain_weave_cubic": plain_weave_cubic, "twill_weave": twill_weave,
          "layer_to_layer": layer_to_layer}


def slave_nodes(textile) -> list:
    """Per yarn, the rows (segment index, t, x, y, z) of TexGen's slave nodes."""
    out = []
    for k in range(textile.GetNumYarns()):
        nodes = textile.GetYarn(k).GetSlaveNodes(tg.CYarn.LINE)
        out.append([[n.GetIndex(), n.GetT(), n.GetPosition().x, n.GetPosition().y, n.GetPosition().z]
                    for n in nodes])
    return out


def main():
    data = {"texgen": tg.__version__, "models": {}}
    for name, make in MODELS.items():
        weave = make()
        weave.AssignDefaultDomain()
        tg.AddTextile(name, weave)
        textile = tg.GetTextile(name)
        textile.GetNumYarns()
        if name.endswith("_cubic"):
            for k in range(textile.GetNumYarns()):
                textile.GetYarn(k).AssignInterpolation(tg.CInterpolationCubic(True, False, False))
        tg.SaveToXML(os.path.join(HERE, f"{name}.tg3"), name, tg.OUTPUT_STANDARD)
        data["models"][name] = {"doc": make.__doc__, "yarns": slave_nodes(textile)}
        tg.DeleteTextile(name)
    path = os.path.join(HERE, "orthogonal.tg3")
    tg.ReadFromXML(path)
    with open(path) as f:
        textile = tg.GetTextile(re.search(r'<Textile [^>]*name="([^"]+)"', f.read()).group(1))
    data["models"]["orthogonal"] = {"doc": "tests/data/texgen/orthogonal.tg3, read back", "yarns": slave_nodes(textile)}
    with open(os.path.join(HERE, "slave_nodes.json"), "w") as f:
        json.dump(data, f, separators=(",", ":"))


if __name__ == "__main__":
    main()
