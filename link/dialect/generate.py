"""Regenerate the committed pymavlink module from ``statefly.xml``.

Run ``python -m link.dialect.generate`` after editing the XML. The module is committed
(readable, no build step, no cache to go stale); ``tests/link/test_dialect.py`` regenerates it
into a temporary folder and fails when the committed copy differs.

Wire protocol 2.0 is forced: mavgen's default, 1.0, silently drops message ids above 255,
which is every StateFly message.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import tempfile
from pathlib import Path

import pymavlink
from pymavlink.generator import mavgen

DIALECT_DIR = Path(__file__).resolve().parent
XML_PATH = DIALECT_DIR / "statefly.xml"
MODULE_PATH = DIALECT_DIR / "statefly.py"
# minimal.xml (HEARTBEAT) comes from the pymavlink wheel, so the standard definitions are
# never copied into this repository.
STANDARD_XML_DIR = Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def generate(out_path: Path) -> None:
    """Write the Python module for the dialect to ``out_path`` (wire protocol 2.0)."""
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        # mavgen resolves <include> relative to the including file: lay both side by side.
        shutil.copy(XML_PATH, work / XML_PATH.name)
        shutil.copy(STANDARD_XML_DIR / "minimal.xml", work / "minimal.xml")
        opts = mavgen.Opts(str(work / "out" / "statefly"), wire_protocol="2.0",
                           language="Python3", validate=True, strict_units=True)
        (work / "out").mkdir()
        chatter = io.StringIO()
        with contextlib.redirect_stdout(chatter):
            ok = mavgen.mavgen(opts, [str(work / XML_PATH.name)])
        if not ok:
            raise RuntimeError(f"mavgen failed on {XML_PATH}:\n{chatter.getvalue()}")
        shutil.copy(work / "out" / "statefly.py", out_path)


def main() -> None:
    generate(MODULE_PATH)
    print(f"wrote {MODULE_PATH}")


if __name__ == "__main__":
    main()
