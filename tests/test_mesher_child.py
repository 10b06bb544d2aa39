"""A mesher child never outlives the jaxweave process that started it (volume.child.run_child).

The mesher is replaced by a sleeping worker that starts like the real ones (``_mesher_child``:
tie to the parent, load IN under the memory limit) and writes its pid and working folder, so
that the tests can kill the parent mid-run and look for the child afterwards."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import jaxweave
from jaxweave.mesh.volume import MeshError
from jaxweave.mesh.volume import child as supervisor

from .helpers import process_running as _alive

SLEEPER = """
import os, sys, time
sys.path.insert(0, {here!r})
import _mesher_child as child
src, dst = child.start(sys.argv[1:])
import numpy as np
child.load_input(np, src)
with open({report!r} + ".tmp", "w") as f:
    f.write(f"{{os.getpid()}} {{os.getcwd()}}")
os.replace({report!r} + ".tmp", {report!r})
time.sleep(120)
"""

PARENT = """
import sys
sys.path.insert(0, {src!r})
from jaxweave.mesh.volume.child import run_child
run_child({worker!r}, "sleeper", {{"x": 1.0}}, 120.0, None)
"""


def _start_parent(tmp_path):
    report = str(tmp_path / "child.txt")
    worker = tmp_path / "sleeper.py"
    worker.write_text(SLEEPER.format(here=os.path.dirname(supervisor.__file__), report=report))
    src = os.path.dirname(os.path.dirname(jaxweave.__file__))
    parent = subprocess.Popen([sys.executable, "-c", PARENT.format(src=src, worker=str(worker))],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not os.path.exists(report):
        if parent.poll() is not None or time.monotonic() > deadline:
            parent.kill()
            pytest.fail(f"the sleeping child did not start: {parent.communicate()[1][-2000:]}")
        time.sleep(0.05)
    with open(report) as f:
        pid, cwd = f.read().split(" ", 1)
    return parent, int(pid), cwd


def _gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    return not _alive(pid)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_to_the_parent_kills_the_child_and_removes_its_folder(tmp_path):
    parent, child, cwd = _start_parent(tmp_path)
    assert _alive(child) and os.path.isdir(cwd)
    parent.send_signal(signal.SIGTERM)
    parent.communicate(timeout=30)
    assert parent.returncode == 128 + signal.SIGTERM
    assert _gone(child), "the mesher child outlived its parent"
    assert not os.path.exists(cwd), "the child's temporary folder was left behind"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG) is Linux-only")
def test_sigkill_to_the_parent_still_ends_the_child(tmp_path):
    parent, child, cwd = _start_parent(tmp_path)
    parent.kill()
    parent.communicate(timeout=30)
    assert _gone(child), "the mesher child outlived its SIGKILLed parent"
    shutil.rmtree(cwd)  # nobody was left to remove it


def test_time_limit_kills_the_child_group(tmp_path):
    report = str(tmp_path / "child.txt")
    worker = tmp_path / "sleeper.py"
    worker.write_text(SLEEPER.format(here=os.path.dirname(supervisor.__file__), report=report))
    with pytest.raises(MeshError, match="sleeper: ran past its time limit of 3 s"):
        supervisor.run_child(str(worker), "sleeper", {"x": 1.0}, 3.0, None)
    with open(report) as f:
        child, cwd = f.read().split(" ", 1)
    assert _gone(int(child))
    assert not os.path.exists(cwd)


ARGV_ECHO = """
import sys
sys.path.insert(0, {here!r})
import _mesher_child as child
src, dst = child.start(sys.argv[1:])
import numpy as np
np.savez(dst, argv=np.array(sys.argv[1:]))
"""


def test_the_childs_command_line_is_the_same_on_every_run(tmp_path):
    """The child's arguments do not depend on the run: its files by their fixed names in its own
    folder, the parent's pid at a fixed width. gmsh's mesh depends on the allocations its process
    made before it: a parent pid written two digits longer gave another mesh of a
    layer-to-layer-32 yarn (4,018 against 4,088 tets) before this."""
    worker = tmp_path / "echo.py"
    worker.write_text(ARGV_ECHO.format(here=os.path.dirname(supervisor.__file__)))
    argv = [str(a) for a in supervisor.run_child(str(worker), "echo", {"x": 1.0}, 60.0, None)["argv"]]
    assert argv == ["in.npz", "out.npz", f"{os.getpid():010d}"]


ENV_ECHO = """
import os, sys
sys.path.insert(0, {here!r})
import _mesher_child as child
src, dst = child.start(sys.argv[1:])
import numpy as np
names = sorted(os.environ)
np.savez(dst, names=np.array(names), values=np.array([os.environ[n] for n in names]))
"""


def test_a_child_given_the_canonical_env_sees_the_same_environment_from_any_shell(tmp_path, monkeypatch):
    """The gmsh child's environment does not follow the user's shell: ``XDG_CACHE_HOME`` set or
    not gave another mesh of layer-to-layer-32 (259,483 against 259,355 tets) before this, from
    a surface equal bit for bit. Only :data:`PASSED_ON` comes through."""
    worker = tmp_path / "env.py"
    worker.write_text(ENV_ECHO.format(here=os.path.dirname(supervisor.__file__)))

    def seen():
        out = supervisor.run_child(str(worker), "env", {"x": 1.0}, 60.0, None, env=supervisor.canonical_env())
        return dict(zip(map(str, out["names"]), map(str, out["values"])))

    first = seen()
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("JAXWEAVE_SOMETHING", "x" * 3000)
    monkeypatch.setenv("LANG", "de_DE.UTF-8")
    monkeypatch.delenv("HOME", raising=False)
    assert seen() == first
    assert "XDG_CACHE_HOME" not in first and "HOME" not in first
    assert first["PYTHONHASHSEED"] == "0" and first["LC_ALL"] == "C"
    monkeypatch.setenv("LD_LIBRARY_PATH", "/opt/somewhere")
    assert seen()["LD_LIBRARY_PATH"] == "/opt/somewhere"


def test_the_gmsh_route_runs_its_children_in_the_canonical_env(monkeypatch):
    """tetrahedralize_surface hands run_child the canonical environment, not this process's."""
    from types import SimpleNamespace

    from jaxweave.mesh.volume import gmsh_route

    seen = []

    def fake_run_child(worker, name, arrays, left, memory_limit, env=None, started=None):
        seen.append(env)
        raise MeshError("stop here")

    monkeypatch.setattr(gmsh_route, "run_child", fake_run_child)
    monkeypatch.setenv("XDG_CACHE_HOME", "/somewhere")
    with np.load(os.path.join(os.path.dirname(__file__), "data", "hxt_refused_region.npz")) as f:
        n = int(f["region"]) + 1
        surface = SimpleNamespace(points=f["points"], triangles=f["triangles"], side_a=f["side_a"],
                                  side_b=f["side_b"], lo=np.zeros(3), hi=np.ones(3), n_regions=n,
                                  region_volumes=lambda: np.ones(n))
    with pytest.raises(MeshError, match="stop here"):
        gmsh_route.tetrahedralize_surface(surface, 1.0)
    assert seen and all(env == supervisor.canonical_env() for env in seen)
