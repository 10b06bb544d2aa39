"""The stage timer of the JSON outputs: JAX's trace, lower and compile seconds of a stage, counted
once where nested jits overlap, from every thread."""

import threading

import jax
import jax.numpy as jnp
import numpy as np

from jaxweave._timing import StageTimes, _union


def test_union_counts_overlaps_once():
    assert _union([]) == 0.0
    assert _union([(0.0, 2.0), (1.0, 3.0), (5.0, 6.0)]) == 4.0
    assert _union([(0.0, 4.0), (1.0, 2.0)]) == 4.0


def test_a_stage_sees_the_compiles_it_causes_and_none_after():
    times = StageTimes()
    scale = float(np.random.default_rng().random())  # a function no other test compiled

    @jax.jit
    def inner(x):
        return jnp.sin(x) * scale

    @jax.jit
    def outer(x):
        return inner(x) + jnp.cos(x)

    x = jnp.ones(64)
    with times.stage("first"):
        with times.stage("nested"):
            outer(x).block_until_ready()
    with times.stage("again"):
        outer(x).block_until_ready()
    out = times.to_dict()
    first, again = out["first"], out["again"]
    assert first["traces"] >= 1 and first["compile"] > 0 and first["lower"] > 0
    assert first["trace"] + first["lower"] + first["compile"] <= first["wall"] + 1e-3
    assert first["run"] >= 0
    assert out["nested"]["traces"] == first["traces"]  # open stages all count
    assert again["traces"] == 0 and again["compile"] == 0


def test_compiles_in_other_threads_count():
    times = StageTimes()
    offset = float(np.random.default_rng().random())
    f = jax.jit(lambda x: x * 3.0 + offset)
    with times.stage("threads"):
        t = threading.Thread(target=lambda: f(jnp.ones(8)).block_until_ready())
        t.start()
        t.join()
    assert times.to_dict()["threads"]["traces"] >= 1
