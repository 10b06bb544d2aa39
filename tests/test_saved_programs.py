"""The saved traced programs (jaxweave._programs): a second process's call reads the program from
disk instead of tracing, gives the same result, and every case it cannot serve is plain jit."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave import _programs, properties


class Pair(eqx.Module):
    x: jax.Array
    y: jax.Array
    tag: tuple = eqx.field(static=True)


traces = []


def _make_kernel():
    def kernel(p: Pair, scale: float):
        traces.append(p.tag)  # Python runs only while tracing
        return Pair(jnp.sin(p.x) * scale, jnp.dot(p.x, p.y), p.tag + (scale,)), jnp.sum(p.y)

    return kernel


def _fresh():
    """The same function as a new object, wrapped anew: what a new process holds (no trace of it
    in JAX's caches, no program in memory)."""
    return _programs.cached_jit(_make_kernel(), static_argnums=1)


@pytest.fixture
def folder(tmp_path):
    before = _programs.folder()
    _programs.set_folder(tmp_path / "programs")
    yield tmp_path / "programs"
    _programs.set_folder(before)


def _pair(n=3):
    return Pair(jnp.linspace(0.0, 1.0, n), jnp.arange(float(n)), ("a", 1))


def test_a_second_process_reads_the_program_instead_of_tracing(folder):
    p = _pair()
    expected = jax.jit(_make_kernel(), static_argnums=1)(p, 2.0)
    traces.clear()
    first = _fresh()(p, 2.0)
    assert len(traces) == 1 and len(list(folder.glob("*.jaxexport"))) == 1
    second = _fresh()(p, 2.0)  # new wrapper: read from disk
    assert len(traces) == 1, "the saved program was traced again"
    for out in (first, second):
        assert out[0].tag == ("a", 1, 2.0)  # the output's static structure comes back too
        for got, want in zip(jax.tree.leaves(out), jax.tree.leaves(expected)):
            np.testing.assert_array_equal(got, want)


def test_each_signature_has_its_own_program(folder):
    f = _fresh()
    f(_pair(3), 2.0)
    f(_pair(4), 2.0)  # another shape
    f(_pair(3), 3.0)  # another static argument
    f(Pair(_pair(3).x, _pair(3).y, ("b",)), 2.0)  # another static field
    assert len(list(folder.glob("*.jaxexport"))) == 4
    np.testing.assert_allclose(f(_pair(4), 3.0)[0].x, 3.0 * np.sin(np.linspace(0, 1, 4)), rtol=1e-15)


def test_tracers_and_non_arrays_take_plain_jit(folder):
    f = _fresh()
    grad = jax.grad(lambda x: f(Pair(x, jnp.ones(3), ("g",)), 2.0)[0].y)(jnp.arange(3.0))
    np.testing.assert_allclose(grad, np.ones(3))
    vmapped = jax.vmap(lambda x: f(Pair(x, jnp.ones(3), ("v",)), 2.0)[1])(jnp.ones((2, 3)))
    np.testing.assert_allclose(vmapped, [3.0, 3.0])
    assert f(Pair(1.0, 2.0, ("scalar",)), 2.0)[1] == 2.0  # Python floats: not arrays
    assert list(folder.glob("*.jaxexport")) == []


def test_a_damaged_file_is_replaced(folder):
    p = _pair()
    _fresh()(p, 2.0)
    (saved,) = folder.glob("*.jaxexport")
    saved.write_bytes(b"not a program")
    traces.clear()
    out = _fresh()(p, 2.0)
    assert len(traces) == 1  # traced again
    np.testing.assert_allclose(out[0].x, 2.0 * np.sin(p.x))
    assert saved.read_bytes() != b"not a program"


def test_a_file_that_names_a_foreign_class_is_not_loaded(folder):
    import pickle

    p = _pair()
    _fresh()(p, 2.0)
    (saved,) = folder.glob("*.jaxexport")

    class Evil:
        def __reduce__(self):
            return (pickle.loads, (b"not reached",))  # a global outside jaxweave, jax and equinox

    saved.write_bytes(pickle.dumps(Evil()))
    traces.clear()
    np.testing.assert_allclose(_fresh()(p, 2.0)[1], np.sum(p.y))
    assert len(traces) == 1  # refused, traced again and rewritten


def test_off_without_a_folder(folder):
    _programs.set_folder(None)
    traces.clear()
    _fresh()(_pair(), 2.0)
    _fresh()(_pair(), 2.0)
    assert len(traces) == 2 and not folder.exists()


def test_the_weave_construction_from_a_saved_program_equals_the_traced_one(folder):
    weave = jw.preset("plain")
    _programs.set_folder(None)
    traced = jw.build_rve(weave)
    _programs.set_folder(folder)
    jw.rve._build._programs.clear()
    saved = jw.build_rve(weave)
    written = {f: f.stat().st_mtime_ns for f in folder.glob("*.jaxexport")}
    jw.rve._build._programs.clear()  # as in a new process: read back from disk
    loaded = jw.build_rve(weave)
    assert written and {f: f.stat().st_mtime_ns for f in folder.glob("*.jaxexport")} == written
    assert str(jax.tree.structure(loaded)) == str(jax.tree.structure(traced))
    assert loaded.groups[1].index == traced.groups[1].index
    for rve in (saved, loaded):
        for got, want in zip(jax.tree.leaves(rve), jax.tree.leaves(traced)):
            np.testing.assert_array_equal(got, want)
    assert float(properties.yarn_volume_fraction(loaded)) == float(properties.yarn_volume_fraction(traced))
