import numpy as np


def central_difference(f, x0: float, h: float = 1e-6) -> float:
    """Central finite difference of a scalar function of one float (float64)."""
    return (float(f(x0 + h)) - float(f(x0 - h))) / (2 * h)


def assert_close_rel(a, b, rtol, atol=0.0, what=""):
    a, b = float(a), float(b)
    assert abs(a - b) <= rtol * max(abs(a), abs(b)) + atol, f"{what}: {a} vs {b}"


def dense_spine(spine, n=20001):
    import jax
    import jax.numpy as jnp

    u = jnp.linspace(0.0, 1.0, n)
    return np.asarray(jax.vmap(spine.evaluate)(u)), np.asarray(u)
