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


@pytest.fixture(scope="session")
def plain_contact_free():
    """The plain weave made contact-free once (inflate_until_contact at its defaults)."""
    from jaxweave.inflate import inflate_until_contact

    return inflate_until_contact(jw.build_rve(jw.preset("plain")))
