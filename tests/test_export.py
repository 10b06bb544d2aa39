"""Yarn tube export: closed, outward, and enclosing the yarn's volume (up to the polygon factor)."""

import numpy as np

import jaxweave as jw
from jaxweave.export import atomic_path, yarn_tubes
from jaxweave.properties import yarn_volumes


def test_tubes_are_closed_outward_and_enclose_the_yarn_volume():
    rve = jw.build_rve(jw.preset("plain"))
    n_u, n_v = 128, 32
    points, triangles, region = yarn_tubes(rve, n_u, n_v)
    volumes = np.asarray(yarn_volumes(rve))
    polygon = (n_v / (2 * np.pi)) * np.sin(2 * np.pi / n_v)  # inscribed polygon / ellipse area
    for k in range(1, rve.n_yarns + 1):
        tri = triangles[region == k]
        directed = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
        assert np.all(counts == 2), f"yarn {k}: not watertight"
        _, counts = np.unique(directed, axis=0, return_counts=True)
        assert np.all(counts == 1), f"yarn {k}: inconsistent orientation"
        p = points[tri]
        vol = np.sum(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2]))) / 6
        # Straight warps: exact polygon prisms; crimped wefts: within the sampling error.
        rtol = 1e-9 if k <= 2 else 2e-3
        assert abs(vol - polygon * volumes[k - 1]) <= rtol * volumes[k - 1], (k, vol, volumes[k - 1])


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    try:
        with atomic_path(str(target)) as tmp:
            with open(tmp, "w") as fh:
                fh.write("half")
            raise RuntimeError("interrupted")
    except RuntimeError:
        pass
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
