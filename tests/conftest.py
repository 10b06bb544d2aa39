import os

# Two xdist workers keep both cores busy already: one thread each for inflate's batches.
os.environ.setdefault("JAXWEAVE_THREADS", "1")
# The suite starts from an empty cache (CI): exporting the traced programs would only cost it
# (jaxweave._programs; tests/test_saved_programs.py turns them on where it checks them).
os.environ.setdefault("JAXWEAVE_PROGRAMS", "off")

# The suite's compiles with LLVM unoptimised (XLA's --xla_backend_optimization_level=0), as a
# debug build: they take about half the time (make test, 2-core AMD EPYC, empty cache: backend
# compiles 649 -> 251 s summed over the workers, the suite 9:33 -> 5:54). The code then runs about
# 4 times slower, which the tests' small inputs barely feel. The results are the same up to
# rounding, and the tests' tolerances come from the problems, not from one compiler's rounding:
# a test that passes at one level and fails at the other has found a bug (one did, see
# jaxweave.projection._samples). JAXWEAVE_TEST_OPT=default keeps XLA's own level, which the
# command line and the studies use: the contract profile runs so (Makefile), as does
# `make test-optimised`.
if os.environ.get("JAXWEAVE_TEST_OPT", "0").strip().lower() != "default":
    _flags = os.environ.get("XLA_FLAGS", "").split()
    if not any(f.startswith("--xla_backend_optimization_level") for f in _flags):
        os.environ["XLA_FLAGS"] = " ".join([*_flags, "--xla_backend_optimization_level=0"])

import jax  # noqa: E402
import pytest  # noqa: E402

from jaxweave._cache import enable_compilation_cache  # noqa: E402

jax.config.update("jax_enable_x64", True)
# The persistent compilation cache, shared by the two workers (and kept for the next run).
enable_compilation_cache()

import jaxweave as jw  # noqa: E402
from jaxweave import _jit_memory  # noqa: E402


@pytest.fixture(autouse=True)
def _code_mappings():
    """A worker compiles many shapes: keep it under the kernel's mapping cap (a worker that
    reached it died in XLA's compiler, see jaxweave._jit_memory)."""
    _jit_memory.release_if_crowded()


class _Presets(dict):
    """name -> (weave, rve) of the presets, each built when first asked for: a worker builds
    (and compiles the construction of) only those its tests use."""

    def __missing__(self, name):
        w = jw.preset(name)
        self[name] = value = (w, jw.build_rve(w))
        return value

    def items(self):
        return [(name, self[name]) for name in jw.preset_names()]


@pytest.fixture(scope="session")
def rves():
    """Every preset, built once per worker: name -> (weave, rve)."""
    return _Presets()


@pytest.fixture(scope="session")
def plain_contact_free():
    """The plain weave made contact-free once (inflate_until_contact at its defaults)."""
    from jaxweave.inflate import inflate_until_contact

    return inflate_until_contact(jw.build_rve(jw.preset("plain")))


# The heaviest test files first: pytest-xdist's loadgroup (with --no-loadscope-reorder, Makefile;
# by default it orders files by their number of tests) gives each worker one file, and the next
# one in this order when it is nearly done, so the long ones start at once and the short ones fill
# in behind them. The order is that of their seconds in make test (benchmarks/profile_tests.py,
# 2026-12-25, at -O0: test_surface 109 s, test_spectral 65 s, test_mesh 64 s, ... test_crimp 11 s).
_HEAVY_FIRST = ("test_surface.py", "test_spectral.py", "test_mesh.py", "test_contact.py", "test_presets.py",
                "test_studies.py", "test_fuzz.py", "test_gradients.py", "test_inflate.py", "test_texgen_write.py",
                "test_cli.py", "test_texgen.py", "test_section_profiles.py", "test_neighbours.py",
                "test_projection.py", "test_straight_yarn.py", "test_crimp.py")


# The files that share the session fixture plain_contact_free (an inflate of some 15 s in each
# worker that asks for it) go to one worker together: make test's `--dist loadgroup` sends each
# xdist_group whole to one worker, and every other file is a group of its own (as --dist loadfile).
_PLAIN_CONTACT_FREE = ("test_surface.py", "test_mesh.py", "test_inflate.py", "test_gmsh_route.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file's own order kept
    if not config.pluginmanager.hasplugin("xdist"):  # (-p no:xdist: no such mark to give)
        return
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("plain_contact_free" if name in _PLAIN_CONTACT_FREE else name))
