"""One line on stderr when a process first compiles (rather than loads from numba's cache)
a package's numba kernels, so that the pause that follows reads as compilation, not a hang;
on a terminal, optionally, a bar of the kernels compiled so far.

Used by the EKF's kernels (``flight.estimator.ekf_kernels``) and the scene's
(``scene.kernels.jit``). It lives in ``link/`` because that is the one package both
``flight/`` and ``scene/`` may import (README's map; ``tests/test_layering.py``), not
because the link needs it: nothing in ``link/`` imports it, and ``link/__init__`` does not
either, so the processes that must not load numba (the GAP8 node) never do.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence

from numba.core import event


class CompileNotice(event.Listener):
    """Listens to numba's ``numba:compile`` events of the kernels defined in ``module``
    (that module or, for a package, any module below it) and prints ``line`` to stderr at
    the first compile start in this process, after calling ``on_first`` (e.g. to prune
    stale caches). With ``kernels`` (the package's compiled functions, read when the first
    compile starts, as the list may still grow at import) and stderr a terminal, a tqdm bar
    then counts the kernels compiled (a kernel compiles the kernels it calls first)."""

    def __init__(self, module: str, line: str, *, kernels: Sequence | None = None,
                 on_first: Callable[[], object] | None = None) -> None:
        self.module = module
        self.line = line
        self.kernels = kernels
        self.on_first = on_first
        self.announced = False
        self._bar = None
        self._done: set[int] = set()

    def _ours(self, ev: event.Event) -> bool:
        name = getattr(ev.data["dispatcher"].py_func, "__module__", None) or ""
        return name == self.module or name.startswith(self.module + ".")

    def on_start(self, ev: event.Event) -> None:
        if self.announced or not self._ours(ev):
            return
        self.announced = True
        print(self.line, file=sys.stderr, flush=True)
        if self.on_first is not None:
            self.on_first()
        if self.kernels is not None and sys.stderr.isatty():
            # Only for a bar on a terminal: no import cost otherwise.
            from tqdm import tqdm

            self._bar = tqdm(total=len(self.kernels), unit="kernel", desc="compiling",
                             leave=False, file=sys.stderr)

    def on_end(self, ev: event.Event) -> None:
        bar = self._bar
        if bar is None or not self._ours(ev) or id(ev.data["dispatcher"]) in self._done:
            return
        self._done.add(id(ev.data["dispatcher"]))
        bar.update(1)
        if len(self._done) == bar.total:
            bar.close()
            self._bar = None


def announce_compiles(module: str, line: str, *, kernels: Sequence | None = None,
                      on_first: Callable[[], object] | None = None) -> CompileNotice:
    """Register a :class:`CompileNotice` for ``module``'s kernels (arguments as there) with
    numba for the rest of the process, and return it."""
    notice = CompileNotice(module, line, kernels=kernels, on_first=on_first)
    event.register("numba:compile", notice)
    return notice
