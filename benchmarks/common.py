"""Shared set-up for the benchmarks: the authors' Table 1 models and the paper's figures,
and what every script's command line shares.

A script imports `interrupt_guard` before anything heavy (Ctrl-C during the imports is
one line), builds its parser with `parser(__doc__)` (the docstring's first paragraph is
the --help description), checks its values with the argparse types `count`, `number`
and `names` (a bad value is one usage line, not a traceback), adds --json with
`add_json_option` and keeps its figures in a `Figures` (the --json path checked before
the work, the figures so far written on Ctrl-C or a library error, the whole at the
end), and runs its ``main`` under `run`: Ctrl-C or SIGTERM ends it with one line and exit
130, a library error (`NNWarpError`, e.g. a `ConvergenceError` midway) with one error
line and exit 2, each writing the figures so far where a `Figures` or `keep_partial`
registered them and a row is done (before that an earlier --json file is left as it
was), and printing the tables of the rows done where the script gave them (``show``; a
script may also print each row as it is done, as runtime.py does). `write_json` writes
strict JSON atomically (`nnwarp.files.write_json`).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

import interrupt_guard
from nnwarp.data.poses import TRAINING_YOUNG
from nnwarp.errors import NNWarpError, stop_mark
from nnwarp.evaluate.bench import DOMAIN_FILES, MODELS, PAPER, RAYLEIGH, load_model
from nnwarp.fem.loads import Gravity
from nnwarp.files import check_output_file
from nnwarp.files import write_json as write_json_file
from nnwarp.mesh.shipped import mesh_path
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.setup import DT

__all__ = [
    "AUTHORS",
    "DOMAIN_FILES",
    "DT",
    "MODELS",
    "PAPER",
    "RAYLEIGH",
    "Figures",
    "add_json_option",
    "add_models_option",
    "add_suite_options",
    "check_json",
    "count",
    "keep_partial",
    "levels",
    "listed",
    "load_domains",
    "load_model",
    "machine",
    "memory_bandwidth",
    "names",
    "number",
    "parser",
    "run",
    "run_errors",
    "runtime_options",
    "suite_models",
    "timed",
    "write_json",
]

ROOT = Path(__file__).resolve().parents[1]
AUTHORS = mesh_path("nnwarp-authors")
"""The authors' meshes: $NNWARP_MESHES/nnwarp-authors, else the copy shipped in nnwarp."""

# The paper's Table 1 and the authors' model files live in the package (one copy), and
# so does `load_model`: (mesh, anchor nodes) of one of the authors' `MODELS`.


def load_domains(name: str, mesh, anchors):
    """The authors' `Domains` of one model (see `DOMAIN_FILES`), without the warnings
    about the few stray tets of their files (`Domains.from_file` moves them)."""
    from nnwarp.substructure.domains import Domains

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Domains.from_file(mesh, AUTHORS / DOMAIN_FILES[name], anchors)


def runtime_options(net_dtype: object = np.float32) -> dict:
    """Keyword arguments of `NNWarpSimulator` (and its reduced and substructured kin) in
    the timed set-up of `nnwarp.evaluate.bench.bench_setup` (benchmarks/runtime.py's):
    gravity, E = 1e4, nu = 0.3, density 1, implicit Euler dt = `DT` (0.01 s), Rayleigh
    `RAYLEIGH` (0.5, 0.01), the net evaluated in ``net_dtype``."""
    return dict(
        young=TRAINING_YOUNG,
        poisson=0.3,
        density=1.0,
        integrator=ImplicitEuler(DT),
        rayleigh=RAYLEIGH,
        field=Gravity(),
        net_dtype=net_dtype,
    )


def run_errors(u: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Relative L2 of displacements (T,n,3) against (T,n,3) over the run,
    sqrt(sum_t |u_t - u*_t|^2 / sum_t |u*_t|^2) ("run"), and at the last frame ("last")."""
    return {
        "run": float(np.linalg.norm(u - ref) / np.linalg.norm(ref)),
        "last": float(np.linalg.norm(u[-1] - ref[-1]) / np.linalg.norm(ref[-1])),
    }


def timed(fn, repeat: int = 1) -> tuple[float, object]:
    """(median seconds, last result) of `repeat` calls of fn()."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "memory_gb_s": memory_bandwidth(),
    }


def memory_bandwidth(megabytes: int = 80, repeat: int = 7) -> float:
    """GB/s of one core streaming an array far larger than the caches (numpy's sum, best
    of `repeat`): the pre-factorized solves stream their factor, so their times follow
    this figure, which on this shared machine moved from 19 to 10 GB/s within an hour."""
    a = np.ones(megabytes * 2**20 // 8)
    best = min(timed(a.sum)[0] for _ in range(repeat))
    return a.nbytes / best / 1e9


def write_json(path: str | None, payload: dict) -> None:
    """Write the figures to ``path`` when one was given: atomically, strict JSON (NaN and
    inf as null, `nnwarp.files.write_json`)."""
    if path:
        write_json_file(path, payload)
        print(f"wrote {path}")


def parser(doc: str | None) -> argparse.ArgumentParser:
    """An ArgumentParser whose description is the first paragraph of ``doc`` (the
    script's docstring), joined into one line."""
    first = (doc or "").strip().split("\n\n")[0]
    return argparse.ArgumentParser(description=" ".join(first.split()))


def count(minimum: int = 1) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {value}")
        return value

    return parse


def number(minimum: float = -math.inf, strict: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number >= ``minimum`` (> it where ``strict``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        low = value > minimum if strict else value >= minimum
        if not (math.isfinite(value) and low):
            sign = ">" if strict else ">="
            raise argparse.ArgumentTypeError(
                f"must be a finite number {sign} {minimum:g}, got {text}"
            )
        return value

    return parse


def names(known: Iterable[str], what: str = "model") -> Callable[[str], list[str]]:
    """An argparse type: a comma-separated list of names, each one of ``known``."""
    choices = list(known)

    def parse(text: str) -> list[str]:
        given = [t.strip() for t in text.split(",") if t.strip()]
        if not given:
            raise argparse.ArgumentTypeError(f"give at least one {what}")
        bad = [t for t in given if t not in choices]
        if bad:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {', '.join(map(repr, bad))}; choose from {', '.join(choices)}"
            )
        return given

    return parse


def listed(item: Callable[[str], object], length: int | None = None) -> Callable[[str], list]:
    """An argparse type: a comma-separated list of values, each checked by ``item``
    (`number` or `count`), at least one, exactly ``length`` of them where given."""

    def parse(text: str) -> list:
        parts = [t.strip() for t in text.split(",")]
        if length is not None and len(parts) != length:
            raise argparse.ArgumentTypeError(
                f"expected {length} comma-separated values, got {len(parts)} in {text!r}"
            )
        if parts == [""]:
            raise argparse.ArgumentTypeError("give at least one value")
        return [item(t) for t in parts]

    return parse


levels = listed(number(0.0, strict=True))
"""An argparse type: comma-separated deformation levels (max |u| of linear elasticity
over the bounding-box diagonal), each a number > 0."""


def add_models_option(
    ap: argparse.ArgumentParser, default: str, known: Iterable[str] = MODELS, what: str = ""
) -> None:
    """--models: comma-separated names of the authors' models (`load_model`), each one of
    ``known`` (default all of `MODELS`; ``what`` says which, in --help)."""
    choices = list(known)
    ap.add_argument(
        "--models",
        type=names(choices),
        default=default,
        help=f"comma-separated, from {what}{', '.join(choices)}",
    )


def add_suite_options(
    ap: argparse.ArgumentParser, models: str | None = "beam shape,table", quick: bool = False
) -> None:
    """The generalization suite's case options (`nnwarp.evaluate.generalization`):
    --models (names or groups, checked by `suite_models` once --meshes is known; None:
    all), --loads, --levels and --meshes. ``quick``: the script has a --quick mode with
    its own models and loads, taken where --models and --loads are not given (None)."""
    from nnwarp.evaluate.generalization import LEVELS, LOADS

    ap.add_argument(
        "--models",
        default=models,
        help="comma-separated model names or groups" + (" (default all)" if models is None else ""),
    )
    ap.add_argument(
        "--loads",
        type=names(LOADS, "load"),
        default=None if quick else ",".join(LOADS),
        help=f"comma-separated loads ({','.join(LOADS)})"
        + ("; default all, --quick: gravity,+x,+z" if quick else ""),
    )
    ap.add_argument(
        "--levels",
        type=levels,
        default=",".join(f"{v:g}" for v in LEVELS),
        help="comma-separated levels, each > 0"
        + (" (--quick keeps those >= 0.1)" if quick else ""),
    )
    ap.add_argument(
        "--meshes",
        default=str(mesh_path("nnwarp-authors").parent),
        help="folder with nnwarp-authors/ and classic/",
    )


def suite_models(ap: argparse.ArgumentParser, known: list, wanted: str, what: str = "") -> list:
    """The suite models of ``known`` (each with ``name`` and ``group``) that --models
    ``wanted`` names or groups; anything else is a usage error naming the choices
    (``what`` qualifies them, e.g. " of --quick")."""
    choices = list(dict.fromkeys([m.name for m in known] + [m.group for m in known]))
    try:
        only = names(choices, "model or group" + what)(wanted)
    except argparse.ArgumentTypeError as exc:
        ap.error(f"argument --models: {exc}")
    return [m for m in known if m.name in only or m.group in only]


def add_json_option(ap: argparse.ArgumentParser, what: str = "the figures") -> None:
    """--json FILE, where a `Figures` writes (``what`` names its contents in --help)."""
    ap.add_argument("--json", default=None, help=f"write {what} to this JSON file")


def check_json(path: str | None) -> None:
    """Check a --json path before the work (a folder, or a path under a file, is an
    error naming it, not a lost run); nothing is made."""
    if path is not None:
        check_output_file(path, "--json")


_PARTIAL: dict[str, object] = {}


def keep_partial(
    path: str | None,
    figures: Callable[[], dict],
    done: Callable[[], bool] | None = None,
    show: Callable[[], object] | None = None,
) -> None:
    """On Ctrl-C or a library error, `run` writes ``figures()`` (the rows finished so
    far), marked ``"interrupted": true`` or with the ``"error"``, to ``path`` (the --json
    file; None: nothing is written), once ``done()`` says a row is done (None: always);
    before that it leaves ``path`` as it was (an earlier run's figures). Once a row is
    done it also calls ``show()`` (where given: the script's tables of the rows done), so
    that the figures are printed, not only written."""
    _PARTIAL.update(path=path, figures=figures, done=done or (lambda: True), show=show)


def _holds_nothing(value: object) -> bool:
    """Whether ``value`` is an empty list or dict, or one of only such (``{"rows": []}``)."""
    if isinstance(value, dict):
        value = list(value.values())
    return isinstance(value, list) and all(_holds_nothing(v) for v in value)


class Figures:
    """What a script writes to its --json file, filled in as the run goes.

    ``Figures("lame", args.json, rows=[])`` checks the path before the work
    (`check_json`), measures the machine (`machine`) and registers itself with
    `keep_partial`, so that Ctrl-C writes the figures done so far. The JSON holds
    "benchmark", "machine" and then ``keys`` in their order: the script fills the lists
    and dicts it passed (``rows`` is ``keys["rows"]``), or replaces a key
    (``report["fit"] = ...``). A key whose value is callable is called at each write (a
    time so far, a summary of the cases done). `write` writes the whole at the end.

    A row is done (`done`, when Ctrl-C or a library error writes the figures so far)
    once a list or dict passed empty (or holding only empty ones, as ``{"rows": []}``)
    holds something; a script whose rows a callable gives passes ``done`` itself. A
    script that prints its tables at the end passes them as ``show``: `run` then prints
    the rows done when it stops early (`keep_partial`).
    """

    def __init__(
        self,
        benchmark: str,
        path: str | None,
        *,
        done: Callable[[], bool] | None = None,
        show: Callable[[], object] | None = None,
        **keys: object,
    ) -> None:
        check_json(path)
        self.path = path
        self.keys: dict[str, object] = {"benchmark": benchmark, "machine": machine(), **keys}
        self._done = done
        self._filled = [k for k, v in keys.items() if _holds_nothing(v)]
        keep_partial(path, self.payload, self.done, show)

    @property
    def rows(self) -> list:
        return self.keys["rows"]  # type: ignore[return-value]

    @property
    def machine(self) -> dict:
        return self.keys["machine"]  # type: ignore[return-value]

    def __getitem__(self, key: str) -> object:
        return self.keys[key]

    def __setitem__(self, key: str, value: object) -> None:
        self.keys[key] = value

    def done(self) -> bool:
        """Whether a row is done: ``done()`` where one was given, else whether a list or
        dict passed empty holds something now (True where none was passed so)."""
        if self._done is not None:
            return self._done()
        return not self._filled or not all(_holds_nothing(self.keys[k]) for k in self._filled)

    def payload(self) -> dict:
        """The figures now (callable values called)."""
        return {k: v() if callable(v) else v for k, v in self.keys.items()}

    def write(self, **final: object) -> None:
        """Write the figures (with ``final`` over the keys of the same name) to --json,
        where one was given."""
        write_json(self.path, {**self.payload(), **final})


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _write_partial(mark: dict) -> str:
    """Print the tables of the rows done (``show`` of `keep_partial`) and write the figures
    so far, with ``mark`` over them, to the --json file that a `Figures` or `keep_partial`
    registered, once a row is done; returns what `run`'s line adds about the file ("" without
    a --json file)."""
    path, figures = _PARTIAL.get("path"), _PARTIAL.get("figures")
    if figures is not None and _PARTIAL["show"] is not None and _PARTIAL["done"]():
        print("(stopped early: the rows done)", flush=True)
        _PARTIAL["show"]()
        sys.stdout.flush()
    if path is None or figures is None:
        return ""
    if not _PARTIAL["done"]():
        if Path(path).exists():
            return f"; no row was done: {path} is left as it was"
        return f"; no row was done: {path} is not written"
    try:
        write_json_file(path, {**figures(), **mark})
    except (NNWarpError, OSError) as exc:  # e.g. the path became a folder meanwhile
        return f"; the figures so far could not be written ({exc})"
    return f"; the figures so far are in {path}"


def run(main: Callable[[], object]) -> None:
    """Run a benchmark's ``main``: Ctrl-C or SIGTERM ends it with one line, exit 130; an
    `NNWarpError` (a bad mesh, option or value found by the library, or a solver failing
    midway) with one error line, exit 2. Both write the figures so far (`keep_partial`),
    marked ``"interrupted": true`` or with the ``"error"`` (its type and message)."""
    name = Path(sys.argv[0]).name
    interrupt_guard.release()  # Ctrl-C is KeyboardInterrupt again, handled below
    before = signal.signal(signal.SIGTERM, _terminate)
    try:
        main()
    except KeyboardInterrupt as exc:
        kept = _write_partial(stop_mark(exc))
        print(f"{name}: interrupted{kept}", file=sys.stderr)
        sys.exit(130)
    except NNWarpError as exc:
        kept = _write_partial(stop_mark(exc))
        print(f"{name}: error: {exc}{kept}", file=sys.stderr)
        sys.exit(2)
    finally:
        signal.signal(signal.SIGTERM, before)  # a caller's own (runpy in the tests)
