import jax
import pytest

jax.config.update("jax_enable_x64", True)

import jaxweave as jw  # noqa: E402


@pytest.fixture(scope="session")
def rves():
    """Every preset built once: name -> (weave, rve)."""
    out = {}
    for name in jw.preset_names():
        w = jw.preset(name)
        out[name] = (w, jw.build_rve(w))
    return out
