"""Traced programs kept on disk: a warm process skips the Python tracing of the heaviest kernels.

The persistent compilation cache (:mod:`jaxweave._cache`) saves XLA's compile, but every process
still traces and lowers each jitted function before it can look the compile up, and for the
largest kernels (a whole weave's construction, the contact check's pair distances) that is seconds
of Python. :func:`cached_jit` is :func:`jax.jit` whose traced and lowered program, per signature
(the static arguments, the pytree structure, shapes and dtypes of the others), is serialised with
:mod:`jax.export` into the cache folder's ``programs/`` (at most :data:`MAX_PROGRAMS` files); a
later process deserialises it and runs it (its compile then comes from the persistent cache).

The saved program is keyed by the signature and by everything that could change what tracing
would give: the source of every jaxweave module, the versions of jax, jaxlib, equinox, optimistix
and lineax, the backend and the x64 flag. It is used only where the cache is on and the call is
concrete; under ``jax.grad``, ``vmap`` or an outer ``jit`` (arguments that are tracers), and for
arguments that are not arrays, the function is plain :func:`jax.jit`. A signature that cannot be
exported (a host callback, say) falls back to plain jit too. Files are written atomically, and
read back by an unpickler that loads no class from outside jaxweave, jax and equinox.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import io
import os
import pickle
import tempfile
import threading
from pathlib import Path

import jax
import numpy as np

__all__ = ["cached_jit", "set_folder", "folder"]

_folder: Path | None = None
_fingerprint: str | None = None
_lock = threading.Lock()


def set_folder(path: Path | None) -> None:
    """Where the traced programs go (``None``: off). Set by
    :func:`jaxweave._cache.enable_compilation_cache`, beside the compilation cache."""
    global _folder
    _folder = None if path is None else Path(path)


def folder() -> Path | None:
    """The folder in use, or ``None`` where the saved programs are off."""
    return _folder


def _environment() -> str:
    """What tracing depends on besides the arguments: jaxweave's sources, library versions,
    the backend and the x64 flag (computed once per process)."""
    global _fingerprint
    if _fingerprint is None:
        h = hashlib.sha256()
        package = Path(__file__).resolve().parent
        for path in sorted(package.rglob("*.py")):
            h.update(str(path.relative_to(package)).encode())
            h.update(path.read_bytes())
        for dist in ("jax", "jaxlib", "equinox", "optimistix", "lineax"):
            try:
                h.update(f"{dist}={importlib.metadata.version(dist)}".encode())
            except importlib.metadata.PackageNotFoundError:
                h.update(f"{dist}=none".encode())
        h.update(f"{jax.default_backend()} x64={jax.config.jax_enable_x64}".encode())
        _fingerprint = h.hexdigest()
    return _fingerprint


class _TreedefPickler(pickle.Pickler):
    """Pickles pytree definitions whose node data hold equinox's ``MISSING`` sentinel, which
    equinox's unflatten compares by identity: it is saved by name and restored as the object."""

    def persistent_id(self, obj):
        return "equinox.MISSING" if obj is _equinox_missing() else None


class _TreedefUnpickler(pickle.Unpickler):
    """Loads classes from jaxweave, jax, equinox and the saved function's own package only (the
    classes of its pytree definitions)."""

    ALLOWED = ("jaxweave", "jax", "jaxlib", "equinox")

    def __init__(self, file, package: str = "jaxweave"):
        super().__init__(file)
        self.allowed = (*self.ALLOWED, package)

    def find_class(self, module, name):
        if module.split(".")[0] not in self.allowed:
            raise pickle.UnpicklingError(f"a saved program names {module}.{name}")
        return super().find_class(module, name)

    def persistent_load(self, pid):
        if pid == "equinox.MISSING":
            return _equinox_missing()
        raise pickle.UnpicklingError(f"unknown persistent id {pid!r}")


@functools.cache
def _equinox_missing():
    try:
        from equinox._module._flatten import MISSING
    except ImportError:  # another equinox layout: treedefs holding it fail the round trip below
        return object()
    return MISSING


def _dumps(obj) -> bytes:
    buf = io.BytesIO()
    _TreedefPickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()


def _loads(data: bytes, package: str = "jaxweave"):
    return _TreedefUnpickler(io.BytesIO(data), package).load()


def _jax_export():
    from jax import export

    return export


#: At most this many saved programs (a few kB to a few MB each); the least recently written go first.
MAX_PROGRAMS = 256


def _bound(where: Path) -> None:
    files = sorted(where.glob("*.jaxexport"), key=lambda f: f.stat().st_mtime)
    for old in files[: max(0, len(files) - MAX_PROGRAMS)]:
        old.unlink(missing_ok=True)


def _aval_key(x) -> tuple:
    weak = bool(getattr(getattr(x, "aval", None), "weak_type", False))
    return tuple(x.shape), str(x.dtype), weak


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class _CachedJit:
    """A jitted function whose traced programs are saved per signature (see the module)."""

    def __init__(self, fun, static_argnums: tuple[int, ...], static_argnames: tuple[str, ...]):
        self._jit = jax.jit(fun, static_argnums=static_argnums, static_argnames=static_argnames)
        self._static_nums = frozenset(static_argnums)
        self._static_names = frozenset(static_argnames)
        self._name = f"{fun.__module__}.{fun.__qualname__}"
        self._package = fun.__module__.split(".")[0]
        self._programs: dict[str, tuple | None] = {}
        functools.update_wrapper(self, fun)

    def __call__(self, *args, **kwargs):
        where = _folder
        if where is None:
            return self._jit(*args, **kwargs)
        statics = ([(i, a) for i, a in enumerate(args) if i in self._static_nums],
                   sorted((k, v) for k, v in kwargs.items() if k in self._static_names))
        dynamic = (tuple(a for i, a in enumerate(args) if i not in self._static_nums),
                   {k: v for k, v in kwargs.items() if k not in self._static_names})
        leaves, treedef = jax.tree.flatten(dynamic)
        if not all(isinstance(x, (jax.Array, np.ndarray)) and not isinstance(x, jax.core.Tracer) for x in leaves):
            return self._jit(*args, **kwargs)
        signature = repr((self._name, len(args), statics, str(treedef), [_aval_key(x) for x in leaves]))
        program = self._programs.get(signature, False)
        if program is False:
            with _lock:
                program = self._programs.get(signature, False)
                if program is False:
                    program = self._load_or_export(where, signature, statics, leaves, treedef)
                    self._programs[signature] = program
        if program is None:
            return self._jit(*args, **kwargs)
        call, out_tree = program
        return jax.tree.unflatten(out_tree, call(*leaves))

    def _load_or_export(self, where: Path, signature: str, statics, leaves, treedef):
        digest = hashlib.sha256((signature + _environment()).encode()).hexdigest()[:40]
        path = where / f"{digest}.jaxexport"
        try:
            saved_signature, blob, tree_blob = _loads(path.read_bytes(), self._package)
            if saved_signature == signature:
                exported = _jax_export().deserialize(bytearray(blob))
                return jax.jit(exported.call), _loads(tree_blob, self._package)
        except FileNotFoundError:
            pass
        except Exception:  # a damaged or foreign file: export again and replace it
            pass
        static_args, static_kwargs = dict(statics[0]), dict(statics[1])
        out_tree = []

        def flat(*flat_leaves):
            dyn_args, dyn_kwargs = jax.tree.unflatten(treedef, flat_leaves)
            dyn = iter(dyn_args)
            n_args = len(dyn_args) + len(static_args)
            full = [static_args[i] if i in static_args else next(dyn) for i in range(n_args)]
            out_leaves, tree = jax.tree.flatten(self._jit(*full, **static_kwargs, **dyn_kwargs))
            out_tree.append(tree)
            return out_leaves

        try:
            exported = _jax_export().export(jax.jit(flat))(*leaves)
            blob = exported.serialize()
            tree_blob = _dumps(out_tree[0])
            if str(_loads(tree_blob, self._package)) != str(out_tree[0]):
                return None
        except Exception:  # not exportable (or not picklable): plain jit for this signature
            return None
        try:
            _write_atomic(path, _dumps((signature, bytes(blob), tree_blob)))
            _bound(where)
        except OSError:  # a read-only cache: still use the program in this process
            pass
        return jax.jit(exported.call), out_tree[0]


def cached_jit(fun=None, *, static_argnums: int | tuple[int, ...] = (), static_argnames: str | tuple[str, ...] = ()):
    """:func:`jax.jit` whose traced program is kept on disk per signature, so that a warm process
    does not trace it again (see the module). Use as ``@cached_jit`` or
    ``@cached_jit(static_argnums=..., static_argnames=...)``; static arguments are keyed by their
    ``repr``, so they must have a faithful one (numbers, strings, tuples, dataclasses of them)."""
    nums = (static_argnums,) if isinstance(static_argnums, int) else tuple(static_argnums)
    names = (static_argnames,) if isinstance(static_argnames, str) else tuple(static_argnames)
    if fun is None:
        return lambda f: _CachedJit(f, nums, names)
    return _CachedJit(fun, nums, names)
