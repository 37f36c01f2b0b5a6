"""How the scene stack compiles its kernels: numba, on first use, cached on disk.

`kernel` is the one decorator of every compiled function in `scene.kernels`:
``nopython``, ``cache=True`` (machine code kept between processes) and
``error_model="numpy"`` (a division by zero gives inf or NaN as in numpy, without the
check that keeps loops from vectorising).

A kernel compiles on its first call in a process that finds no cached code for it (the
first run after an install or after any kernel module changed: 20-50 s of one core),
and the first such compilation in a process prints one line to stderr, then (on a
terminal) a bar of the kernels compiled so far. Later processes
load the machine code from the cache (about 0.5 s, plus 0.35 s to import numba).
`scene.render.warm_up` does either for every kernel up front, e.g. before forking
campaign workers.

The cache: :func:`cache_dir`, a directory named after a hash of all of this package's
sources, so that editing any kernel module recompiles every kernel (numba itself checks
only the file of the function it compiled, and these kernels call across modules). Its
base: ``NUMBA_CACHE_DIR`` if set; otherwise ``__pycache__`` in this package if writable;
otherwise (a read-only install) :data:`USER_CACHE_DIR`, ``$XDG_CACHE_HOME/statefly/numba``
(``~/.cache/statefly/numba``). When this package's own ``__pycache__`` is the base, a compile
removes the directories of older sources beside it (a few MB each; no other checkout uses
them); the shared bases are left alone, since another install may still use theirs.
Only these kernels use it; other numba users in the process keep numba's defaults.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import numba

from link.compile_notice import announce_compiles

USER_CACHE_DIR = (Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
                  / "statefly" / "numba")
_PACKAGE_DIR = Path(__file__).resolve().parent
#: The default base: this package's own __pycache__.
_IN_TREE = _PACKAGE_DIR / "__pycache__"


def _sources_hash() -> str:
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE_DIR.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def _base_dir() -> Path:
    if numba.config.CACHE_DIR:               # NUMBA_CACHE_DIR
        return Path(numba.config.CACHE_DIR)
    try:
        _IN_TREE.mkdir(exist_ok=True)
        writable = os.access(_IN_TREE, os.W_OK)
    except OSError:
        writable = False
    return _IN_TREE if writable else USER_CACHE_DIR


_CACHE_DIR = _base_dir() / f"kernels-{_sources_hash()}"
#: Every kernel of the package, as `kernel` made it (the compile bar's total).
_KERNELS: list = []


def cache_dir() -> Path:
    """Where this process keeps and looks for the compiled kernels."""
    return _CACHE_DIR


def prune_stale(cache: Path) -> list[Path]:
    """Remove the ``kernels-*`` directories beside ``cache`` in this package's own
    ``__pycache__`` (older sources' code); returns what it removed. Elsewhere: nothing."""
    if cache.parent != _IN_TREE:
        return []
    stale = [d for d in cache.parent.glob("kernels-*") if d.is_dir() and d != cache]
    for directory in stale:
        shutil.rmtree(directory, ignore_errors=True)
    return stale


def kernel(function):
    """Compile `function` with the scene stack's numba settings (module docstring)."""
    # numba fixes a function's cache directory when the decorator runs: point it at ours
    # for this call only.
    saved, numba.config.CACHE_DIR = numba.config.CACHE_DIR, str(_CACHE_DIR)
    try:
        compiled = numba.njit(cache=True, error_model="numpy")(function)
    finally:
        numba.config.CACHE_DIR = saved
    _KERNELS.append(compiled)
    return compiled


# The pause of a first compile is said on stderr, with a bar of the kernels on a terminal;
# the first compile also prunes older sources' caches (module docstring).
announce_compiles(
    __package__,
    f"{__package__}: compiling the renderer's kernels (once after an install or a change, "
    f"20-50 s; cached in {_CACHE_DIR})",
    kernels=_KERNELS, on_first=lambda: prune_stale(_CACHE_DIR))
