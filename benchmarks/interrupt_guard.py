"""Imported first by every benchmark script, before its heavy imports (numpy, scipy, numba,
torch, nnwarp): a Ctrl-C while they load ends the script with one line and exit 130, as
`common.run` does once ``main`` runs, instead of a KeyboardInterrupt traceback from deep
inside an import. `common.run` gives Python's own Ctrl-C back (`release`) as it starts.

It does so only where the script is the program (``python benchmarks/x.py``, or
``runpy.run_path`` of it) and Ctrl-C is Python's default: a test importing a script as a
module keeps its own, and a process started with Ctrl-C ignored (large.py's workers)
keeps it ignored. SIGTERM during the imports keeps its default: the process ends
quietly.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _interrupted(signum: int, frame: object) -> None:
    print(f"{Path(sys.argv[0]).name}: interrupted", file=sys.stderr, flush=True)
    raise SystemExit(130)


def release() -> None:
    """Python's own Ctrl-C (KeyboardInterrupt) back, where this module holds it."""
    if signal.getsignal(signal.SIGINT) is _interrupted:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _script_is_main() -> bool:
    main = getattr(sys.modules.get("__main__"), "__file__", None)
    return main is not None and Path(main).resolve().parent == HERE


if signal.getsignal(signal.SIGINT) is signal.default_int_handler and _script_is_main():
    signal.signal(signal.SIGINT, _interrupted)
