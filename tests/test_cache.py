"""The persistent compilation cache (jaxweave._cache): where it lives, how it is turned off, and
that a second process reads what the first one wrote."""

import os
import subprocess
import sys

from jaxweave import cli
from jaxweave._cache import COMPILER_FLAGS, cache_dir, set_compiler_flags

_COMPILE = """
import jax
jax.config.update("jax_enable_x64", True)
from jaxweave._cache import enable_compilation_cache
print(enable_compilation_cache())
import jaxweave as jw
from jaxweave.properties import yarn_volume_fraction
rve = jw.build_rve(jw.preset("plain"))
print(float(yarn_volume_fraction(rve)))
"""


def test_cache_folder_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXWEAVE_CACHE_DIR", "off")
    assert cache_dir() is None
    monkeypatch.setenv("JAXWEAVE_CACHE_DIR", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"
    monkeypatch.delenv("JAXWEAVE_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_dir() == tmp_path / "jaxweave" / "xla"


def test_no_cache_flag_turns_it_off_for_the_run_and_its_children(monkeypatch, capsys):
    monkeypatch.setenv("JAXWEAVE_CACHE_DIR", "/somewhere")
    assert cli.main(["--no-cache", "presets", "--json"]) == 0
    assert os.environ["JAXWEAVE_CACHE_DIR"] == "off"
    capsys.readouterr()


def test_saved_programs_are_on_by_default_beside_the_cache_and_off_on_request(monkeypatch, tmp_path):
    from jaxweave import _programs
    from jaxweave._cache import enable_compilation_cache

    before = _programs.folder()
    try:
        monkeypatch.delenv("JAXWEAVE_PROGRAMS")  # tests/conftest.py sets it off for the suite
        assert enable_compilation_cache(tmp_path) == tmp_path
        assert _programs.folder() == tmp_path / "programs"
        monkeypatch.setenv("JAXWEAVE_PROGRAMS", "off")
        enable_compilation_cache(tmp_path)
        assert _programs.folder() is None
    finally:
        enable_compilation_cache()  # the suite's own cache folder again
        _programs.set_folder(before)


def test_compiler_flags_are_added_but_never_override_the_users(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert set_compiler_flags().split() == list(COMPILER_FLAGS)
    assert set_compiler_flags().split() == list(COMPILER_FLAGS)  # not added twice
    mine = "--xla_cpu_use_fusion_emitters=true --xla_force_host_platform_device_count=2"
    monkeypatch.setenv("XLA_FLAGS", mine)
    assert set_compiler_flags() == mine
    # The test process itself runs with them, or with the user's own choice of those options
    # (tests/conftest.py enables the cache first thing).
    monkeypatch.undo()
    assert all(f.split("=")[0] in os.environ["XLA_FLAGS"] for f in COMPILER_FLAGS)


def test_a_second_process_reads_what_the_first_wrote(tmp_path):
    """With a size bound, JAX stamps an entry's access time file on every hit: after a second
    identical run, some entry written by the first was read."""
    env = dict(os.environ, JAXWEAVE_CACHE_DIR=str(tmp_path))
    first = subprocess.run([sys.executable, "-c", _COMPILE], env=env, capture_output=True, text=True, check=True)
    assert first.stdout.splitlines()[0] == str(tmp_path)
    stamps = {p.name: p.read_bytes() for p in tmp_path.glob("*-atime")}
    assert stamps, "the first run wrote no entry"
    second = subprocess.run([sys.executable, "-c", _COMPILE], env=env, capture_output=True, text=True, check=True)
    assert second.stdout == first.stdout
    assert any(tmp_path.joinpath(name).read_bytes() != old for name, old in stamps.items())
