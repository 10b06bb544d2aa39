"""fTetWild's random seeds pinned in the mesher child (jaxweave.mesh.seed): the same input gives
the same tets on one thread."""

import numpy as np
import pytest

from jaxweave.mesh import seed
from jaxweave.mesh.volume.tetmesh import box_triangles
from jaxweave.mesh.volume.tetwild import run_tetwild

needs_library = pytest.mark.skipif(seed.seed_library() is None, reason="no C++ compiler to build the seed library")


def _nested_boxes():
    """A unit box around a smaller box off its centre: a small input fTetWild meshes in seconds."""
    p1, t1 = box_triangles(np.zeros(3), np.ones(3))
    p2, t2 = box_triangles(np.array([0.2, 0.3, 0.25]), np.array([0.7, 0.6, 0.8]))
    return np.concatenate([p1, p2]), np.concatenate([t1, t2 + len(p1)])


@needs_library
def test_pinned_seeds_repeat_the_mesh():
    points, tri = _nested_boxes()
    runs = [run_tetwild(points, tri, 0.08, 1e-3, 120.0, 1, 10.0, False, opt_iter=10) for _ in range(2)]
    assert runs[0][2] and runs[1][2]  # pinned
    assert len(runs[0][1]) > 500
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


@needs_library
def test_seed_library_is_built_once_and_preloaded(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    seed._CACHE.clear()
    lib = seed.seed_library()
    assert lib.startswith(str(tmp_path)) and lib.endswith(".so")
    assert seed.seed_library() == lib  # cached
    env, pinned = seed.seeded_env({"LD_PRELOAD": "/other.so"})
    assert pinned and env["LD_PRELOAD"] == f"{lib} /other.so"
    seed._CACHE.clear()


def test_no_compiler_means_random_seeds(monkeypatch):
    monkeypatch.setattr(seed, "_compiler", lambda: None)
    env, pinned = seed.seeded_env({"PATH": "/usr/bin"})
    assert not pinned and "LD_PRELOAD" not in env
