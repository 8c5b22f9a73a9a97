"""The `nnwarp` command line: a thin layer of argument parsing over the library."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import stat
import sys
import threading
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from nnwarp import __version__
from nnwarp.data.poses import TRAINING_YOUNG
from nnwarp.errors import NNWarpError, Terminated, stop_mark
from nnwarp.fem.materials import canonical_material
from nnwarp.files import write_json
from nnwarp.nn.nets import SHIPPED
from nnwarp.sim import setup as defaults
from nnwarp.sim.dynamics_fix import DEFAULT_FIX, DYNAMICS_FIX_CHOICES
from nnwarp.sim.recording import series_pattern

NET_NAMES = ", ".join(SHIPPED)
"""The shipped nets, which every --net takes by name besides a file."""


class HELP(argparse.ArgumentDefaultsHelpFormatter):
    """--help with every option's default: argparse's "(default: X)", unless the option's
    help text states its default itself (one whose default is None or unset says what that
    means; argparse's "(default: None)" after it was a second, wrong one)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def _check_outputs(args: argparse.Namespace) -> None:
    """Check a command's output paths before any work (`nnwarp.files.check_output_file`,
    `check_output_folder`): its parser's ``outputs`` default maps option names (argparse
    dests) to "file" or "folder"; options not given (None) are skipped."""
    from nnwarp.files import check_output_file, check_output_folder

    for dest, kind in getattr(args, "outputs", {}).items():
        value = getattr(args, dest, None)
        if value is not None:
            check = check_output_file if kind == "file" else check_output_folder
            check(value, "--" + dest.replace("_", "-"))


INPUT_FILES = {
    "mesh": "mesh",
    "anchors": "anchor",
    "domains": "domains",
    "net": "network",
    "t_net": "network",
    "beam_net": "network",
}
"""What the input-file options of `_check_inputs` (argparse dests) name: a file of this
kind, or a keyword their command takes instead."""


def input_problem(dest: str, value: str, keywords: tuple[str, ...] = ()) -> str | None:
    """What is wrong with an input file named by an option, or None if it is there.

    Parameters
    ----------
    dest : the option's argparse dest, a key of `INPUT_FILES` (``"mesh"``: a mesh file,
        a beam's name or a shipped mesh's; ``"anchors"``: a file or a condition, which is
        parsed later; the nets: a file or a shipped net's name).
    value : the option's value, a path relative to the working directory.
    keywords : values that name no file (``"auto"``), passed as they are.

    Returns
    -------
    The message, without the option's name: the problem and the absolute path.
    """
    from nnwarp.mesh.generate import BEAM_KINDS
    from nnwarp.mesh.io import on_disk
    from nnwarp.mesh.load import mesh_file
    from nnwarp.mesh.shipped import present
    from nnwarp.nn.nets import shipped_name

    kind = INPUT_FILES[dest]
    if value in keywords:
        return None
    path = Path(value)
    if dest == "mesh":
        if ("box" if value == "beam" else value) in BEAM_KINDS:
            return None
        path = Path(mesh_file(value))  # a shipped mesh's name gives its path
    elif dest == "domains":
        path = on_disk(path)  # a .gz twin is read as the file
    if path.is_file() or (dest == "mesh" and present(path) and not path.is_dir()):
        return None
    if path.exists():
        what = "a folder" if path.is_dir() else "not a regular file"
        return f"{path.absolute()} is {what}, not {'an' if kind == 'anchor' else 'a'} {kind} file"
    if dest == "anchors" and any(c in value for c in "<>"):
        return None  # a condition, checked when it is parsed
    if kind == "network" and shipped_name(value) is not None:
        return None
    verb = "is looked for in" if dest == "mesh" else "is taken from"  # as a scene's messages
    said = f"no {kind} file {Path(value).absolute()} (a relative path {verb} the working directory)"
    if dest == "mesh":
        return f"{said}, nor a shipped mesh named {value!r}"
    if dest == "anchors":
        return f"{said}, nor a shipped mesh's file, and not a condition like 'x > 2.9'"
    if dest == "domains":
        said += ", nor a shipped mesh's file"
    if kind == "network":
        return f"{said}, nor a shipped net of that name ({NET_NAMES})"
    if keywords:
        return f"{said}, nor {' or '.join(repr(k) for k in keywords)}"
    return said


def _check_inputs(args: argparse.Namespace) -> None:
    """Check, before any work, the input files a command's options name
    (`input_problem`): its parser's ``inputs`` default maps option names (argparse dests)
    to the keywords the option takes besides a file; options not given (None) are skipped.
    The message names the option and the absolute path."""
    from nnwarp.errors import ParameterError
    from nnwarp.mesh.io import on_disk
    from nnwarp.mesh.shipped import find_mesh

    for dest, keywords in getattr(args, "inputs", {}).items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        if dest in ("anchors", "domains") and value not in keywords:
            shipped = None if on_disk(value).exists() else find_mesh(value)
            if shipped is not None and on_disk(shipped).is_file():  # a shipped mesh's file
                value = str(shipped)  # (e.g. nnwarp-authors/dragon4.domains.txt)
                setattr(args, dest, value)
        problem = input_problem(dest, str(value), keywords)
        if problem is not None:
            raise ParameterError(f"--{dest.replace('_', '-')}: {problem}")


def _write_json(path: str | None, data: object) -> None:
    """Write a command's figures when ``--json PATH`` was given (`nnwarp.files.write_json`:
    atomic, non-finite numbers as null)."""
    if path:
        write_json(path, data)
        print(f"wrote {path}")


@contextmanager
def _kept_when_stopped(
    path: str | None,
    done: Callable[[], dict | None],
    show: Callable[[dict], str] | None = None,
    keep: Callable[[dict], None] | None = None,
    part: str | None = None,
) -> Iterator[None]:
    """Keep a command's finished units when Ctrl-C, SIGTERM or a library error
    (`NNWarpError`, e.g. a `ConvergenceError` midway) stops it in the block.

    ``done()`` is the figures of the units finished so far (None when none has, and
    then nothing is written): marked by `stop_mark` (``"interrupted": true`` or
    ``"error"``; the dict under the key ``part`` too, the stage that was cut short), they
    are printed (``show``, e.g. the command's table), written to ``--json PATH`` and
    handed to ``keep`` (the command's other outputs, e.g. compare's ``--out`` folder), in
    that order; then the interrupt or error goes on to `main`'s message and exit status
    (130, or 143 for SIGTERM; 2 for an error)."""
    try:
        yield
    except (KeyboardInterrupt, NNWarpError) as exc:
        figures = done()
        if figures is not None:
            mark = stop_mark(exc)
            kept = {**figures, **mark}
            if part is not None:
                kept[part] = {**kept[part], **mark}
            if show is not None:
                print(show(kept))
            if path:
                _write_json(path, kept)
            if keep is not None:
                keep(kept)
        raise


EXTRAS = {
    "torch": "train",
    "pyvista": "render",
    "imageio": "render",
    "imageio_ffmpeg": "render",
    "polyscope": "view",
    "coacd": "domains",
    "dask": "dask",
    "distributed": "dask",
    "numba": "fast",
    "pytetwild": "mesh",
    "fast_simplification": "mesh",
    "sksparse": "cholmod",
}
"""Top-level module of an optional dependency -> the pip extra that installs it."""


def install_hint(exc: ModuleNotFoundError) -> str | None:
    """The message for a missing optional dependency, or None for any other import error.

    Parameters
    ----------
    exc : the error raised by ``import X``; ``exc.name`` is the missing module.
    """
    top = (exc.name or "").partition(".")[0]
    extra = EXTRAS.get(top)
    if extra is None:
        return None
    hint = f"pip install 'nnwarp[{extra}]'"
    if top == "torch":
        hint += " (CPU only: pip install torch --index-url https://download.pytorch.org/whl/cpu)"
    return f"this command needs {top}, which is not installed; install it with {hint}"


def _mesh_info(args: argparse.Namespace) -> int:
    from nnwarp.mesh.io import read_mesh
    from nnwarp.mesh.load import mesh_file

    mesh = read_mesh(mesh_file(args.mesh))  # a file, or a shipped mesh by name
    c, r = mesh.bounding_sphere
    info = {
        "name": mesh.name,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "volume": mesh.volume,
        "boundary_faces": int(len(mesh.boundary_faces)),
        "edges": int(len(mesh.edges)),
        "bbox_min": mesh.X.min(axis=0).tolist(),
        "bbox_max": mesh.X.max(axis=0).tolist(),
        "bounding_sphere": [c.tolist(), r],
    }
    print(json.dumps(info, indent=2))
    return 0


def _mesh_convert(args: argparse.Namespace) -> int:
    from nnwarp.mesh.io import check_mesh_output, read_mesh, write_mesh
    from nnwarp.mesh.load import mesh_file

    check_mesh_output(args.out)
    mesh = read_mesh(mesh_file(args.mesh))
    write_mesh(mesh, args.out)
    print(f"wrote {args.out} ({mesh.n_nodes} nodes, {mesh.n_tets} tets)")
    why = []  # an anchor file in the source's numbering would pick other nodes, unsaid
    if mesh.index_base != 0:
        why.append(f"numbered its nodes from {mesh.index_base}")
    if mesh.node_map is not None:
        why.append("had nodes no tet uses (dropped)")
    if why:
        print(
            f"nnwarp: note: {args.out} numbers its nodes from 0 in order; {args.mesh}"
            f" {' and '.join(why)}: anchor, DOF and point-force files in its numbering"
            " pick other nodes of the new file",
            file=sys.stderr,
        )
    return 0


def _mesh_tetrahedralize(args: argparse.Namespace) -> int:
    from nnwarp.errors import ParameterError
    from nnwarp.mesh.io import check_mesh_output, write_mesh
    from nnwarp.mesh.tetrahedralize import tetrahedralize, tetrahedralize_surface

    given = {"--max-volume": args.max_volume, "--min-ratio": args.min_ratio}
    tetgens = [k for k, v in given.items() if v is not None]
    if args.mesher == "ftetwild" and tetgens:  # fTetWild has no such bounds: never ignored
        raise ParameterError(
            f"{' and '.join(tetgens)} {'are' if len(tetgens) > 1 else 'is'} TetGen's:"
            " not with --mesher ftetwild (give --edge-length or --target-tets for its size)"
        )
    min_ratio = 1.5 if args.min_ratio is None else args.min_ratio
    check_mesh_output(args.out)
    if args.max_volume is not None:  # TetGen's own volume bound, as before
        mesh = tetrahedralize_surface(args.surface, max_volume=args.max_volume, min_ratio=min_ratio)
        mesher, extra = "tetgen", ""
    else:
        say = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
        mesh, report = tetrahedralize(
            args.surface,
            target_tets=args.target_tets,
            edge_length=args.edge_length,
            min_ratio=min_ratio,
            mesher=args.mesher,
            progress=say,
        )
        mesher = report.mesher
        extra = f", {report.seconds:.1f} s"
        if report.fallback_reason and report.mesher == "ftetwild":
            extra += f"; TetGen not used: {report.fallback_reason}"
    write_mesh(mesh, args.out)
    print(f"wrote {args.out} ({mesh.n_nodes} nodes, {mesh.n_tets} tets; mesher {mesher}{extra})")
    return 0


def _mesh_domains(args: argparse.Namespace) -> int:
    from nnwarp.errors import ParameterError
    from nnwarp.mesh.generate import BEAM_KINDS, beam_shape_domains
    from nnwarp.mesh.io import read_mesh, write_domains
    from nnwarp.mesh.load import anchor_file_of, load_mesh, mesh_file
    from nnwarp.substructure.domains import Domains, domains_table

    tuning = {k: getattr(args, k) for k in ("threshold", "min_fraction", "seed") if k in args}
    if tuning and not args.auto:
        raise ParameterError("--threshold, --min-fraction and --seed are --auto's: give --auto")
    resolution = _beam_resolution(args.resolution, args.mesh)
    kind = "box" if args.mesh == "beam" else args.mesh
    if kind not in BEAM_KINDS and args.anchors is None:
        spec = mesh_file(args.mesh)  # a shipped mesh's name too (it was "file not found")
        if anchor_file_of(spec) is None:  # no anchors: free-floating
            mesh, anchors = read_mesh(spec), None
        else:
            mesh, anchors = load_mesh(spec, None, resolution)
    else:
        mesh, anchors = load_mesh(args.mesh, args.anchors, resolution)
    if args.auto:
        from nnwarp.substructure.decompose import decompose

        labels = decompose(mesh, **tuning, anchors=anchors)  # the rest: decompose's defaults
        domains = Domains.from_labels(mesh, labels, anchors)
    elif args.domains is not None:
        domains = Domains.from_file(mesh, args.domains, anchors)
    elif kind in BEAM_KINDS:  # the generator's own parts (beam_like keeps the tet order)
        domains = Domains.from_labels(mesh, beam_shape_domains(kind, resolution), anchors)
    else:
        raise ParameterError(f"{args.mesh}: give a domains file (--domains FILE) or --auto")
    print(domains_table(domains))
    if args.out:
        write_domains(args.out, domains.labels, domains.n_domains)
        print(f"wrote {args.out} ({domains.n_domains} domains, {mesh.n_tets} tets)")
    return 0


def _add_mesh_domains(msub: argparse._SubParsersAction) -> None:
    md = msub.add_parser(
        "domains",
        help="substructuring domains: table, graph edges and cycles",
        formatter_class=HELP,
        description="Domains from the authors' *.domains.txt file, CoACD convex"
        " decomposition (--auto, the 'domains' extra) or, for a generated beam shape,"
        " the generator's stem and arms; the root is the domain holding the anchors.",
    )
    md.add_argument("mesh", help='tet mesh file, "beam", or a beam shape (T, L, arrow, ...)')
    md.add_argument(
        "--anchors",
        default=None,
        help="anchor DOF file or predicate like 'x > 2.9' (default: <mesh>.constraint.txt,"
        " a beam's +x end, or none: free-floating)",
    )
    src = md.add_mutually_exclusive_group()
    src.add_argument("--domains", default=None, help="domains file (authors' format)")
    src.add_argument("--auto", action="store_true", help="convex decomposition with CoACD")
    unset = argparse.SUPPRESS  # given or not: they are --auto's only
    md.add_argument(
        "--threshold", type=float, default=unset, help="--auto concavity (default 0.05)"
    )
    md.add_argument(
        "--min-fraction", type=float, default=unset, help="--auto: merge smaller (default 0.01)"
    )
    md.add_argument("--seed", type=int, default=unset, help="--auto: CoACD's seed (default 0)")
    md.add_argument(
        "--resolution", default=None, help="stem cells of a generated beam (default 24,4,4)"
    )
    md.add_argument("--out", default=None, help="write the labels (authors' format) here")
    md.set_defaults(
        func=_mesh_domains, outputs={"out": "file"}, inputs={"anchors": (), "domains": ()}
    )


def _data_generate(args: argparse.Namespace) -> int:
    from nnwarp.data.dataset import GenerationConfig
    from nnwarp.data.poses import PoseConfig
    from nnwarp.data.runner import generate_dataset
    from nnwarp.errors import ParameterError

    if args.dask_scheduler is not None and args.workers is not None:
        raise ParameterError(
            "--workers counts local processes: with --dask-scheduler the cluster's workers"
            " run the fields; give one of them"
        )
    mesh = args.mesh
    if mesh != "beam":
        from nnwarp.mesh.generate import BEAM_KINDS
        from nnwarp.mesh.load import mesh_file

        if mesh in BEAM_KINDS:  # (passed the input check, then "file not found")
            raise ParameterError(
                f"--mesh {mesh}: data generate makes poses of a mesh file or of 'beam' (the"
                " paper's training beam); the generated beam shapes are for simulate,"
                " compare and the family (nnwarp.data.family.write_family writes them)"
            )
        mesh = mesh_file(mesh)  # a shipped mesh by name, as simulate and compare take it
    anchors = args.anchors
    if anchors is None:  # the mesh's own anchor file, as every other command takes it
        from nnwarp.mesh.load import anchor_file_of

        beside = None if mesh == "beam" else anchor_file_of(mesh)
        anchors = "x > 2.9" if beside is None else str(beside)
    config = GenerationConfig(
        mesh=mesh,
        anchors=anchors,
        poses=args.poses,
        pose=PoseConfig(
            material=args.material,
            young=args.young,
            steps=args.steps,
            max_displacement=args.max_displacement,
            linear=args.linear_pose,
        ),
        poisson_range=(args.poisson_min, args.poisson_max),
        circular_fraction=args.circular_fraction,
        directions=args.directions,
        fields_per_shard=args.fields_per_shard,
        seed=args.seed,
    )
    manifest = generate_dataset(
        config,
        args.out,
        workers=1 if args.workers is None else args.workers,
        dask_scheduler=args.dask_scheduler,
        progress=not args.quiet,
    )
    print(_generation_summary(args.out, manifest))
    return 0


def _generation_summary(out: str, manifest: dict) -> str:
    """The summary line of `data generate`; when the poses differ from --poses, why.

    --poses is rounded up to whole force fields of up to --steps poses each, and a field's
    ramp ends early when a pose passes --max-displacement (that pose is kept) or Newton
    fails (the poses before it are kept); the shards record each field's poses and stop.
    """
    t, config = manifest["totals"], manifest["config"]
    got, asked, steps = t["poses"], config["poses"], config["pose"]["steps"]
    shards, n_fields = manifest["shards"], len(manifest["fields"])
    pairs = f"{t['pairs']} pairs in {len(shards)} shards"
    if got == asked:
        return f"{out}: {got} poses, {pairs}"
    head = (
        f"{got} of the {asked} poses asked for" if got < asked else f"{got} poses ({asked} asked)"
    )
    line = f"{out}: {head}, {pairs}: {n_fields} force fields of up to {steps} poses (--steps)"
    counts = [n for s in shards for n in s.get("field_poses", [])]
    stops = [r for s in shards for r in s.get("field_stops", [])]
    if len(stops) != n_fields:  # shards of an older nnwarp record no stops
        return line + f", {n_fields * steps - got} poses short of that"
    cap = config["pose"]["max_displacement"]
    for reason, what in (
        ("cap", f"passed the --max-displacement cap {cap:g}"),
        ("newton", "failed to converge (Newton)"),
    ):
        short = [steps - n for n, r in zip(counts, stops, strict=True) if r == reason]
        if any(short):
            line += f"; {sum(n > 0 for n in short)} {what} and ended {sum(short)} poses early"
    return line


def _train(args: argparse.Namespace) -> int:
    from nnwarp.data.dataset import Dataset
    from nnwarp.data.training import train_dataset  # needs torch: its install hint first
    from nnwarp.errors import ParameterError, TrainingError
    from nnwarp.nn.checkpoint import beside_net, checkpoint_path
    from nnwarp.nn.train import DEFAULT_HIDDEN, TrainConfig

    folders = [Path(d).resolve() for d in args.data]
    twice = next((d for i, d in enumerate(folders) if d in folders[:i]), None)
    if twice is not None:  # its poses would count twice, in training and validation
        raise ParameterError(f"dataset {twice} is given twice")
    material = Dataset(args.data[0], verify=False).material  # a bad folder: before training

    hidden = tuple(args.hidden) if args.hidden else DEFAULT_HIDDEN.get(material, (16, 16))
    config = TrainConfig(
        hidden=hidden, lr=args.lr, batch_size=args.batch_size, epochs=args.epochs, seed=args.seed
    )
    try:
        mlp, history = train_dataset(
            args.data,
            args.out,
            config,
            progress=not args.quiet,
            force=args.force,
            resume=not args.restart,
        )
    except TrainingError as exc:  # a bad net, not a bad input: exit 1
        print(f"nnwarp: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # say where the finished epochs are kept
        how = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
        kept = checkpoint_path(args.out)
        where = (
            f"the finished epochs are in {kept}: run the same command to resume"
            if kept.exists()
            else "no epoch had finished: nothing was written"
        )
        print(f"nnwarp: {how}; {where}", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    zero = (mlp.metadata or {}).get("zero_val_mse_physical")
    beside = "" if zero is None else f" (the zero net's: {zero:.3e})"
    print(  # the MSE the write gate compares; the standardized one reads ~1 for any net
        f"wrote {args.out} ({mlp.layer_sizes}); validation MSE"
        f" {history['val_mse_physical'][-1]:.3e}{beside}; curves in"
        f" {beside_net(args.out, '.png')}"
    )
    return 0


def _demo(args: argparse.Namespace) -> int:
    from nnwarp.demo import run_demo

    run_demo(Path(args.out), quick=args.quick)
    return 0


def _extrapolation(args: argparse.Namespace) -> int:
    from nnwarp.evaluate.extrapolation import markdown_table, partial_table, run_study, to_json

    done: dict[str, dict] = {"magnitude": {"rows": []}, "direction": {"rows": []}}
    rows = done["magnitude"]["rows"], done["direction"]["rows"]
    # (an interrupted study printed no table of its finished rows)
    with _kept_when_stopped(args.json, lambda: done if any(rows) else None, partial_table):
        result = run_study(
            quick=args.quick,
            out=args.out,
            on_row=lambda sweep, row: done[sweep]["rows"].append(row),
        )
    print(markdown_table(result))
    print(f"plots: {', '.join(result['plots'])}")
    _write_json(args.json, to_json(result))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from nnwarp.errors import ParameterError
    from nnwarp.evaluate.accuracy import markdown_table, run_evaluation
    from nnwarp.evaluate.reference import ReferenceMaterial
    from nnwarp.nn.nets import load_net_by_name_or_path, load_shipped_net

    shipped = args.material or "neo-hookean"
    net = load_net_by_name_or_path(args.net) if args.net else load_shipped_net(shipped)
    trained = net.metadata.get("material")
    if trained is not None:
        trained = canonical_material(trained)
    if args.net and args.material and trained != args.material:  # it would be ignored
        raise ParameterError(
            f"--material {args.material} picks the shipped net, and --net {args.net} is a"
            f" net for {trained or 'no named material'}: give one of them"
        )
    # full FEM in the net's own material (it was Neo-Hookean for every net)
    material = ReferenceMaterial(name=trained or shipped)
    parts: list[dict] = []  # the evaluation so far, kept when stopped
    with _kept_when_stopped(args.json, lambda: parts[-1] if parts else None, markdown_table):
        results = run_evaluation(
            net,
            dataset=args.dataset,
            out=args.out,
            quick=args.quick,
            material=material,
            progress=not args.quiet,
            net_name=args.net or f"the shipped {shipped} net",
            on_part=parts.append,
        )
    print(markdown_table(results))
    split = "beam test split"  # accuracy.heldout_fields' group of the dataset's test fields
    if args.dataset and not any(s["name"] == split for s in results.get("summary", [])):
        print(f"no {split!r} row: {args.dataset} has no test split")
    if args.generalization:
        from nnwarp.evaluate import generalization
        from nnwarp.mesh.shipped import mesh_path

        say = None if args.quiet else (lambda line: print(line, file=sys.stderr))
        meshes = mesh_path("nnwarp-authors").parent  # the folder with it and classic/
        done: list[dict] = []

        def so_far() -> dict:  # the evaluation and the cases done
            summary = generalization.summarize(done) if done else {}
            cases = {"cases": done, "summary": summary}
            return {**results, "generalization": cases}

        with _kept_when_stopped(args.json, so_far, part="generalization"):
            suite = generalization.run_suite(
                meshes,
                quick=args.quick,
                progress=say,
                net=net,
                on_case=done.append,
                material=material.name,  # the net's (it was Neo-Hookean for every net)
            )
        print("\n## Generalization (static equilibria off the beam)\n")
        print(generalization.markdown(suite))
        results["generalization"] = generalization.to_json(suite)
    _write_json(args.json, results)
    return 0


def _integer_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= low."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = low - 1
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        return value

    return parse


_count = _integer_at_least(0)
_positive = _integer_at_least(1)


def _finite_number(text: str) -> float:
    """An argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    from nnwarp.errors import ParameterError

    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise ParameterError(f"{what} must be {n} comma-separated numbers, got {text!r}")
    return vals


def _counts(text: str, n: int, what: str) -> tuple[int, ...]:
    """n positive integers from "a,b,c" (`_floats`, refusing fractions: 2.5 was cut to 2)."""
    from nnwarp.errors import ParameterError

    vals = _floats(text, n, what)
    if not all(v.is_integer() and v >= 1 for v in vals):
        raise ParameterError(f"{what} must be {n} comma-separated whole numbers >= 1, got {text!r}")
    return tuple(int(v) for v in vals)


def _beam_resolution(text: str | None, mesh: str) -> tuple[int, int, int]:
    """--resolution of a generated beam (`_counts`; default 24,4,4); refused with a mesh
    file, which it would not change."""
    from nnwarp.errors import ParameterError
    from nnwarp.mesh.generate import BEAM_KINDS

    if text is not None and ("box" if mesh == "beam" else mesh) not in BEAM_KINDS:
        raise ParameterError(f"--resolution is for a generated beam; {mesh} is a mesh file")
    return _counts("24,4,4" if text is None else text, 3, "--resolution")


def _compare(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from nnwarp.errors import ParameterError
    from nnwarp.evaluate.compare import (
        OUTPUT_FILES,
        CompareConfig,
        beside_domains,
        default_net,
        markdown_table,
        parse_methods,
        run_comparison,
        to_json,
        write_outputs,
    )
    from nnwarp.fem.materials import check_body_force, check_density, check_gravity
    from nnwarp.mesh.load import load_constrained
    from nnwarp.nn.nets import load_net_by_name_or_path

    if args.direction is not None and args.gravity is not None:  # the direction replaces it
        raise ParameterError(
            "--direction is a body force instead of gravity: give --direction or --gravity"
        )
    if args.static and args.frames is not None:  # a static comparison steps no run
        raise ParameterError(
            "--frames is the length of a run: not with --static (--timing-frames sets the"
            " frames timed per method)"
        )
    if not args.static and args.timing_frames is not None:
        raise ParameterError("--timing-frames is --static's: give --static, or --frames")
    gravity = _floats(args.gravity or ",".join(map(str, defaults.GRAVITY)), 3, "--gravity")
    check_gravity(gravity, "--gravity")  # huge ones overflowed the forces, naming neither
    check_density(args.density, "--density")
    if args.direction is None and args.magnitude != 1.0:
        raise ParameterError("--magnitude scales the --direction body force: give --direction")
    if not (math.isfinite(args.magnitude) and args.magnitude > 0):
        raise ParameterError(f"--magnitude must be a number > 0, got {args.magnitude}")
    check_body_force(args.magnitude, "--magnitude")  # 1e300 overflowed to "force_scale ..."
    if args.workers != 1 and args.domains is None:
        raise ParameterError("--workers splits the substructured row: give --domains FILE|auto")
    if args.json is not None and args.out is not None:  # (it was replaced, unsaid: a kept
        target = Path(args.json).resolve()  # reference by the JSON was solved again)
        own = target.name in OUTPUT_FILES or re.fullmatch(r"full-\w+\.npz", target.name)
        if target.parent == Path(args.out).resolve() and own:
            raise ParameterError(
                f"--json {args.json}: compare writes {target.name} in --out itself; give"
                " another file name"
            )
    if args.direction is None and not any(gravity):
        raise ParameterError(
            "no load: --gravity 0,0,0 and no --direction (every method would stay at rest)"
        )
    resolution = _beam_resolution(args.resolution, args.mesh)
    mesh, anchors, partial = load_constrained(args.mesh, args.anchors, resolution)
    config = CompareConfig(
        material=args.material,
        young=args.young,
        poisson=args.poisson,
        density=args.density,
        rayleigh=_floats(args.rayleigh, 2, "--rayleigh"),
        damping=args.damping,
        integrator=args.integrator,
        dt=args.dt,
        frames=CompareConfig.frames if args.frames is None else args.frames,
        gravity=gravity,
        direction=_floats(args.direction, 3, "--direction") if args.direction else None,
        magnitude=args.magnitude,
        static=args.static,
        timing_frames=(
            CompareConfig.timing_frames if args.timing_frames is None else args.timing_frames
        ),
        net_dtype=args.net_dtype,
        refine=args.refine,
        dynamics_fix=args.dynamics_fix,
        domains=args.domains,
        workers=args.workers,
        fixed_dofs=tuple(int(d) for d in partial),
        choose_by=args.choose_by or "estimate",
    )
    # a static comparison off the beam chooses NNWarp for the body unless a net is named
    spec = args.net or default_net(args.mesh, args.static)
    if args.choose_by is not None and spec != "auto":  # (it was recorded and ignored)
        raise ParameterError(
            f"--choose-by is --net auto's choice among nets, and the net is {spec!r}: give"
            " --net auto (or --static off the beam), or drop --choose-by"
        )
    config = replace(config, net_label=spec)
    if spec == "auto":
        net = "auto"
        if args.static and args.domains is None:  # the domains shipped with the mesh
            found = beside_domains(args.mesh, mesh.n_tets)
            if found is not None:
                config = replace(config, choice_domains=found)
                if not args.quiet:
                    print(f"auto: substructured candidate on {found}", file=sys.stderr)
    elif spec == "shipped":
        net = None
        if "nnwarp" in parse_methods(args.methods):  # before full FEM and the baselines run
            from nnwarp.nn.nets import shipped_net_path

            shipped_net_path(args.material)  # (it failed at the nnwarp row, minutes on)
    else:
        net = load_net_by_name_or_path(spec, expect_material=args.material)
    say = None if args.quiet else (lambda line: print(line, file=sys.stderr))
    done: list[dict] = []  # the methods finished so far, kept when stopped

    def write(result: dict) -> None:  # --out: the table and plots (of the methods done)
        if args.out:
            for path in write_outputs(mesh, result, args.out):
                print(f"wrote {path}")

    with _kept_when_stopped(args.json, lambda: done[-1] if done else None, markdown_table, write):
        result = run_comparison(
            mesh,
            anchors,
            parse_methods(args.methods),
            config,
            net,
            say,
            on_row=done.append,
            reference_folder=args.out,  # full FEM's reference kept there, and reused
        )
    print(markdown_table(result))
    write(result)
    _write_json(args.json, to_json(result))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from nnwarp.errors import ParameterError
    from nnwarp.evaluate.bench import DOMAIN_FILES, MODELS, bench_model, markdown_table
    from nnwarp.mesh.shipped import present

    names = [m.strip() for m in args.models.split(",") if m.strip()]
    if not names:
        raise ParameterError(f"--models names no model, got {args.models!r}")
    twice = next((m for i, m in enumerate(names) if m in names[:i]), None)
    if twice is not None:  # it was timed twice, in two rows of the same model
        raise ParameterError(f"--models names {twice!r} twice")
    unknown = [m for m in names if m not in MODELS]  # all before any work (a typo last
    if unknown:  # was found once the others were timed)
        raise ParameterError(f"--models: unknown {unknown[0]!r}; choose from {', '.join(MODELS)}")
    if args.frames < 1:
        raise ParameterError(f"--frames must be >= 1, got {args.frames}")
    if args.workers is not None and args.no_substructured:  # (it was taken and ignored)
        raise ParameterError(
            "--workers counts the substructured runs' processes: drop it or --no-substructured"
        )
    if args.workers is not None and not any(m in DOMAIN_FILES for m in names):
        raise ParameterError(  # (taken and ignored: no model of these is substructured)
            f"--workers counts the substructured runs' processes, and none of {args.models!r}"
            f" has domains (those that do: {', '.join(DOMAIN_FILES)})"
        )
    workers = None if args.no_substructured else (2 if args.workers is None else args.workers)
    if args.authors is not None:  # its files there, before any model is timed
        for name in names:
            domains = [DOMAIN_FILES[name]] if workers is not None and name in DOMAIN_FILES else []
            for file in (*MODELS[name], *domains):
                if not present(Path(args.authors) / file):
                    raise ParameterError(f"--authors {args.authors}: no {file} there")
    rows: list[dict] = []
    kept = {"rows": rows}  # the models timed so far, kept when stopped
    with _kept_when_stopped(
        args.json, lambda: kept if rows else None, lambda k: markdown_table(k["rows"])
    ):
        for name in names:
            rows.append(
                bench_model(
                    name,
                    frames=args.frames,
                    folder=args.authors,
                    workers=workers,
                    net_dtype=args.net_dtype,
                )
            )
            if not args.quiet:
                print(f"{name}: {rows[-1]['frame_ms']:.2f} ms/frame", file=sys.stderr)
    print(markdown_table(rows))
    _write_json(args.json, {"rows": rows})
    return 0


def _export_formats(text: str) -> list[str]:
    """``--export obj,gltf`` -> ["obj", "gltf"] (an argparse type: errors are usage errors)."""
    from nnwarp.errors import ParameterError
    from nnwarp.render.export import parse_formats

    try:
        formats = parse_formats(text)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not formats:  # --export '' ran and exported nothing
        raise argparse.ArgumentTypeError(f"{text!r} names no format: give obj, gltf or obj,gltf")
    return formats


def _scene_file(path: str, instead: str):  # noqa: ANN202 - a nnwarp.scene.Scene
    """The scene file at ``path`` (`Scene.from_toml`); a mesh file given in its place is
    refused as one, with what to give ``instead``."""
    from nnwarp.errors import ParameterError
    from nnwarp.mesh.io import MESHIO_READ_SUFFIXES, WRITE_SUFFIXES
    from nnwarp.scene import Scene

    suffix = Path(path.removesuffix(".gz")).suffix.lower()
    if suffix in (*MESHIO_READ_SUFFIXES, *WRITE_SUFFIXES, ".veg"):
        raise ParameterError(f"{path}: a mesh file, not a scene (.toml); {instead}")
    return Scene.from_toml(path)


def _simulate(args: argparse.Namespace) -> int:
    from nnwarp.errors import NetFileError, ParameterError
    from nnwarp.nn.nets import net_file
    from nnwarp.scene import Scene, run_scene
    from nnwarp.sim.residual import unresolved_reading

    scene = _scene_file(args.scene, f"give it as --mesh {args.scene}") if args.scene else Scene()
    given = {k: getattr(args, k) for k in SIMULATE_FLAGS if hasattr(args, k)}
    if "out" in given:
        given["folder"] = given.pop("out")
    if given.get("net", "shipped") != "shipped":  # a file, or a shipped net by name
        given["net"] = str(net_file(given["net"]))
    device = getattr(args, "device", None)
    # --device cpu: the torch step on the CPU; no --device: numpy
    device = "cpu" if device is None else ("torch-cpu" if device == "cpu" else device)
    scene = scene.with_overrides(**given)
    if args.json is not None:  # checked up front (_check_outputs) but for the folder the run makes
        folder = Path(scene.resolve(scene.output.folder)).resolve()
        target = Path(args.json).resolve()
        if target == folder or target in folder.parents:
            what = "is the output" if target == folder else "is a folder above the output"
            raise ParameterError(
                f"--json {args.json}: {what} folder {folder}, which the run makes; give a file name"
            )
        if target.parent == folder and series_pattern(scene.output.name).match(target.name):
            raise ParameterError(
                f"--json {args.json}: the run writes {target.name} itself (its frame series"
                f" in {folder}), which the JSON would replace; give another file name"
            )
    if scene.colliders and device != "cpu":
        on = " on the CPU" if args.device == "cpu" else ""
        raise ParameterError(
            f"[[colliders]]: contact runs with the numpy step only, and --device {args.device}"
            f" runs NNWarp's torch step{on}: drop --device"
        )
    # (as [method] on_residual in a scene: "warn", the default, needs no threshold)
    if given.get("on_residual", "warn") != "warn" and scene.method.max_residual is None:
        raise ParameterError(
            f"--on-residual {given['on_residual']} acts on frames over a threshold: give"
            " --max-residual R (or [method] max_residual in the scene)"
        )
    # the files written after the frames, checked before them: a folder named frame.glb
    # was found after the whole run, and the --json file was lost with it
    from nnwarp.files import check_output_file

    ends = [(f"{scene.output.name}.gif", "the GIF")] if scene.output.gif else []
    if args.export and "gltf" in args.export:
        ends.append((f"{scene.output.name}.glb", "--export gltf"))
    if args.export and "obj" in args.export and scene.colliders:
        ends.append((f"{scene.output.name}_colliders.obj", "--export obj"))
    for name, what in ends:
        check_output_file(Path(scene.resolve(scene.output.folder)) / name, what)
    try:
        result = run_scene(scene, not args.quiet, device)
    except (ParameterError, NetFileError) as exc:  # without a scene file the keys are
        if args.scene:  # the options' own
            raise
        raise ParameterError(_as_options(str(exc))) from None
    except (KeyboardInterrupt, Terminated) as exc:  # the frames written so far: --json, ...
        done = getattr(exc, "scene_result", None)
        if done is not None:
            _write_json(args.json, done.summary())
            _simulate_outputs(done, args.export, scene.output.frames)
        raise
    print(f"wrote {result.pvd} ({result.frames} frames, {result.seconds:.1f} s)")
    figures = result.summary()
    if "residual_max" in figures:
        print(
            f"physics check: relative step residual mean {figures['residual_mean']:.3g}, max"
            f" {figures['residual_max']:.3g} (frame {figures['residual_max_frame']});"
            f" elements with J < 0.1: at most {figures['inverted_max']}"
            + (
                f"; {figures['over_threshold']} frame(s) over max_residual"
                + (
                    " before their refinement (the figures above are after it)"
                    if scene.method.on_residual == "refine"
                    else ""
                )
                if figures["over_threshold"]
                else ""
            )
        )
        if not figures["residual_resolved"]:  # (E = 1e20 under gravity read 3.8e3)
            print(
                "  these are the round-off of the material's internal forces (floor"
                f" {figures['residual_floor']:.3g}):"
                f" {unresolved_reading(figures['residual_floor'], 'poses')}"
            )
        share = figures.get("residual_interface_share")
        if share is not None:  # (a large, growing residual went unexplained)
            print(
                f"  substructured: {100 * share:.0f} % of that frame's squared residual lies"
                " at the domains' interfaces, whose kinks full FEM does not have (docs/scenes.md)"
            )
    _write_json(args.json, figures)  # first: the frames' figures are in no other file
    _simulate_outputs(result, args.export, scene.output.frames)
    if result.stopped:
        print(f"nnwarp: stopped early: {result.stopped}", file=sys.stderr)
        net = scene.method.net
        if net != "shipped" and not result.stopped.startswith("interrupted"):
            print(
                f"nnwarp: the net {net} may be the cause too (one written with train --force?):"
                f" check it with nnwarp evaluate --net {net}",
                file=sys.stderr,
            )
        return 1
    return 0


SCENE_KEY_OPTIONS = {
    "[method] net = ": "--net ",
    "[method] name = ": "--method ",
    "[method] net": "--net",
    "[method] name": "--method",
    "[material] model": "--material",
    "[mesh] domains": "--domains",
    "'torch-cpu'": "--device cpu",
}
"""The scene keys a flags-only `simulate` sets, and the options that set them (an error
found while its scene was built named keys the user never wrote)."""


def _as_options(message: str) -> str:
    """An error message of a flags-only `simulate` with its scene keys named as options."""
    for key, option in SCENE_KEY_OPTIONS.items():
        message = message.replace(key, option)
    return message


def _simulate_outputs(result, export: list[str] | None, frames: int) -> None:  # noqa: ANN001
    """Report ``simulate``'s GIF and write its ``--export`` files, of the frames done
    (``result``: a `nnwarp.scene.SceneResult`); those of a run stopped early or
    interrupted are marked partial, of the ``frames`` asked for."""
    partial = f"partial: {result.frames} of {frames} frames" if result.stopped else ""
    if result.gif is not None:
        print(f"wrote {result.gif}" + (f" ({partial})" if partial else ""))
    if export and result.frames:
        from nnwarp.render.export import export_series

        try:
            written = export_series(result.pvd, export, result.colliders)
        except OSError as exc:  # a full disk: one line, the frames and --json are written
            from nnwarp.errors import NNWarpError

            raise NNWarpError(f"--export: could not write {exc.filename or ''}: {exc}") from None
        objs = [p for p in written if p.suffix == ".obj" and not p.stem.endswith("_colliders")]
        if objs:
            stem = objs[0].parent / (result.pvd.stem + "_*.obj")
            print(f"wrote {stem} ({partial or f'{len(objs)} frames'})")
        for p in written:
            if p not in objs:  # the animation, and the colliders' OBJ (no frames)
                animated = partial and p.suffix == ".glb"
                print(f"wrote {p}" + (f" ({partial})" if animated else ""))


def _solve(args: argparse.Namespace) -> int:
    from nnwarp.sim.residual import unresolved_reading
    from nnwarp.solve import solve_scene

    scene = _scene_file(args.scene, f'name it in a scene: [mesh] path = "{args.scene}"')
    progress = None if args.quiet else (lambda line: print(line, flush=True))
    # --method with the refinement (the file's [method] name refused a --refine meant for
    # --method nnwarp or auto); auto solves NNWarp, its own choice of net is solve_scene's
    method = {} if args.method is None else {"method": args.method.replace("auto", "nnwarp")}
    if args.refine is not None or method:
        scene = scene.with_overrides(refine=args.refine, **method)
    result = solve_scene(scene, args.method, args.out, progress)
    figures = result.summary()
    print(
        f"{result.method}: {'converged' if result.converged else 'NOT converged'},"
        f" max |u| {figures['max_displacement']:.6g}, max von Mises"
        f" {figures['von_mises_max']:.6g} Pa ({result.seconds:.2f} s)"
    )
    print(
        f"physics check: relative residual {figures['relative_residual']:.3g}"
        f" (|r| {figures['residual_norm']:.3g}, largest nodal {figures['residual_max_node']:.3g});"
        f" elements with J < 0.1: {figures['inverted']}, min J {figures['min_j']:.4g}"
    )
    if not figures["residual_resolved"]:
        print(
            "  that is the round-off of the material's internal forces (floor"
            f" {figures['residual_floor']:.3g}): {unresolved_reading(figures['residual_floor'])}"
        )
    if result.estimate is not None:
        print(
            f"error estimate: {result.estimate:.3g} (relative to the displacement, without a"
            " reference: what one refinement step would still add)"
        )
    if result.choice is not None:
        print(f"auto: {result.choice.reason}")
    if result.stability is not None:
        print(f"buckling check: {result.stability['line']}")
    print(f"wrote {result.vtu}")
    _write_json(args.json, figures)
    return 0 if result.converged else 1


def _add_solve(sub: argparse._SubParsersAction) -> None:
    from nnwarp.scene import METHOD_NAMES

    so = sub.add_parser(
        "solve",
        help="the static equilibrium of a scene by any method, written as a VTU field",
        description="Static equilibrium of a scene's loads by one method (sim.equilibrium):"
        " <out>/static.vtu with point data displacement, von_mises, green_strain, residual"
        " and fixed_components, and the physics check's residual summary.",
        formatter_class=HELP,
    )
    so.add_argument("scene", help="scene TOML file (docs/scenes.md)")
    so.add_argument(
        "--method",
        choices=(*METHOD_NAMES, "auto"),
        default=None,
        help="default: the scene's [method] name; auto: NNWarp chosen for the body (the beam"
        " net, the family net and, with [mesh] domains, substructured NNWarp: the static"
        " pose of smallest error estimate)",
    )
    so.add_argument(
        "--refine",
        type=_count,
        default=None,
        help="nnwarp (or auto): quasi-Newton iterations refining the static pose toward the"
        " material's equilibrium (default: the scene's [method] refine, else 0)",
    )
    so.add_argument("--out", default=None, help="output folder (default: [output] folder)")
    so.add_argument("--json", default=None, help="also write the figures to this JSON file")
    so.add_argument("--quiet", action="store_true", help="no progress lines")
    so.set_defaults(func=_solve, outputs={"json": "file"})


def _render(args: argparse.Namespace) -> int:
    from nnwarp.errors import ParameterError
    from nnwarp.render.series import render_series

    if args.fps is not None:
        if Path(args.out).suffix.lower() == ".png":  # (it was taken and ignored)
            raise ParameterError("--fps is the rate of a .gif or .mp4; a .png is one frame")
        if not (math.isfinite(args.fps) and args.fps > 0):
            raise ParameterError(f"--fps must be a positive number, got {args.fps:g}")
    path = render_series(args.frames, args.out, field=args.field, fps=args.fps)
    print(f"wrote {path}")
    return 0


def _view(args: argparse.Namespace) -> int:
    from nnwarp.render.viewer import check_screenshot, make_viewer, run_viewer, scene_viewer

    if args.screenshot is not None:
        check_screenshot(args.screenshot)  # before the model is built
    elif args.frames is not None:  # (it was taken and ignored)
        from nnwarp.errors import ParameterError

        raise ParameterError("--frames counts the steps before --screenshot: give --screenshot")

    if args.mesh.endswith(".toml"):  # a scene: its bodies, loads and colliders
        from nnwarp.errors import ParameterError

        preset = {"material": "neo-hookean", "young": defaults.YOUNG}
        preset |= {"poisson": defaults.POISSON, "dt": defaults.DT}
        model = {"--anchors": args.anchors, "--net": args.net, "--gravity": args.gravity or None}
        model |= {
            f"--{k}": getattr(args, k)
            for k in ("material", "young", "poisson", "dt")
            if getattr(args, k) != preset[k]
        }
        given = [k for k, v in model.items() if v is not None]
        if given:
            verb = "applies" if len(given) == 1 else "apply"
            raise ParameterError(
                f"nnwarp view {args.mesh}: a scene sets its own model; {', '.join(given)}"
                f" {verb} to a mesh (edit the scene instead)"
            )
        from nnwarp.scene import Scene, build_simulator

        viewer = scene_viewer(build_simulator(Scene.from_toml(args.mesh)), pull=args.pull)
    else:
        viewer = make_viewer(
            args.mesh,
            anchors=args.anchors,
            net=args.net,
            material=args.material,
            young=args.young,
            poisson=args.poisson,
            dt=args.dt,
            gravity=args.gravity,
            pull=args.pull,
        )
    frames = 30 if args.frames is None else args.frames
    path = run_viewer(viewer, screenshot=args.screenshot, frames=frames)
    if path is not None:
        print(f"wrote {path}")
    return 0


SIMULATE_FLAGS = (
    "mesh",
    "anchors",
    "domains",
    "workers",
    "method",
    "net",
    "material",
    "young",
    "poisson",
    "density",
    "integrator",
    "dt",
    "frames",
    "out",
    "gif",
    "refine",
    "max_residual",
    "on_residual",
    "dynamics_fix",
)
"""`nnwarp simulate` options that override a scene file (absent unless given)."""


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    from nnwarp.scene import METHOD_NAMES, Scene

    d = Scene()
    si = sub.add_parser(
        "simulate",
        help="simulate a scene (TOML file and/or options), write VTU+PVD frames",
        formatter_class=HELP,
        description="Options given on the command line override the scene file's values;"
        " without a scene file the defaults below describe the beam under gravity.",
    )
    si.add_argument("scene", nargs="?", default=None, help="scene file (.toml, docs/scenes.md)")
    opt = {"default": argparse.SUPPRESS}
    si.add_argument(
        "--mesh",
        **opt,
        help=f'mesh file, "beam" or a beam shape (default: {d.mesh.generator})',
    )
    si.add_argument(
        "--anchors",
        **opt,
        help="anchor DOF file or predicate like 'x > 2.9' (default: <mesh>.constraint.txt,"
        " or a beam's +x end)",
    )
    si.add_argument(
        "--domains",
        **opt,
        help="substructured NNWarp on these domains: a *.domains.txt file, 'auto' (CoACD)"
        " or 'generator' (a beam shape's parts); default: none",
    )
    si.add_argument(
        "--workers",
        type=int,
        choices=(1, 2),
        **opt,
        help="with --domains: step the domains in 1 process or split over 2 (one per core);"
        " default: the scene's [mesh] workers, else 1",
    )
    si.add_argument(
        "--method",
        **opt,
        help=f"{' | '.join(METHOD_NAMES)} (default: {d.method.name})",
    )
    si.add_argument(
        "--net",
        **opt,
        help=f'NNWarp\'s net: a file (.npz), a shipped net ({NET_NAMES}) or "shipped" (that'
        f" of --material) (default: {d.method.net})",
    )
    si.add_argument(
        "--material",
        **opt,
        type=canonical_material,
        help=f"material of full FEM / the net (default: {d.material.model})",
    )
    si.add_argument(
        "--young", type=float, **opt, help=f"Young's modulus, Pa (default: {d.material.young})"
    )
    si.add_argument(
        "--poisson", type=float, **opt, help=f"Poisson's ratio (default: {d.material.poisson})"
    )
    si.add_argument("--density", type=float, **opt, help=f"kg/m^3 (default: {d.material.density})")
    si.add_argument(
        "--integrator",
        **opt,
        help=f"implicit-euler or newmark (default: {d.integrator.name})",
    )
    si.add_argument("--dt", type=float, **opt, help=f"time step, s (default: {d.integrator.dt})")
    si.add_argument(
        "--frames", type=int, **opt, help=f"number of time steps (default: {d.output.frames})"
    )
    si.add_argument("--out", **opt, help=f"output folder (default: {d.output.folder})")
    si.add_argument(
        "--gif", action="store_true", **opt, help="also render a GIF (needs the render extra)"
    )
    si.add_argument(
        "--refine",
        type=_count,
        **opt,
        help="nnwarp: quasi-Newton iterations refining each step toward the material's"
        f" solution (default: {d.method.refine})",
    )
    si.add_argument(
        "--max-residual",
        type=float,
        **opt,
        help="relative step residual above which --on-residual acts (default: none)",
    )
    si.add_argument(
        "--on-residual",
        choices=("warn", "refine", "stop"),
        **opt,
        help="warn once, refine that frame (nnwarp) or stop with exit 1 (default: warn)",
    )
    si.add_argument(
        "--dynamics-fix",
        choices=DYNAMICS_FIX_CHOICES,
        **opt,
        help="nnwarp: correction of its linear dynamics (docs/results.md, Dynamics;"
        f" default: {d.method.dynamics_fix}, i.e. {DEFAULT_FIX} on the CPU and none on a"
        " device; none: the paper's NNWarp)",
    )
    si.add_argument("--json", default=None, help="write the run's figures (residuals) here")
    si.add_argument(
        "--export",
        type=_export_formats,
        default=None,
        help="also write the surface for engines and Blender: obj (one OBJ per frame),"
        " gltf (one animated .glb), or obj,gltf",
    )
    si.add_argument(
        "--device",
        choices=["cpu", "cuda"],
        **opt,
        help="run NNWarp's step in torch on this device (cuda: the GPU; cpu: the torch path"
        " on the CPU, e.g. to check it) (default: the numpy step on the CPU)",
    )
    si.add_argument("--quiet", action="store_true", help="no progress bar")
    si.set_defaults(
        func=_simulate,
        outputs={"json": "file"},
        inputs={"mesh": (), "anchors": (), "domains": ("auto", "generator"), "net": ("shipped",)},
    )


def _isomorphism(args: argparse.Namespace) -> int:
    from nnwarp.evaluate.isomorphism import (
        markdown_table,
        parse_shapes,
        run_isomorphism_study,
        to_json,
    )
    from nnwarp.nn.nets import load_net_by_name_or_path, load_shipped_net

    def net(spec: str | None, shipped: str):  # noqa: ANN202 - nnwarp.nn.mlp.MLP
        if spec is None:
            return load_shipped_net(shipped)
        return load_net_by_name_or_path(spec, expect_material="neo-hookean")

    shapes = parse_shapes(args.shapes) if args.shapes else None
    nets = {
        "beam net": net(args.beam_net, "neo-hookean"),
        "T net": net(args.t_net, "neo-hookean-T"),
    }
    say = None if args.quiet else (lambda line: print(line, file=sys.stderr))
    done: list = []  # the shapes finished so far, kept when stopped
    with _kept_when_stopped(
        args.json, lambda: to_json(done) if done else None, lambda _: markdown_table(done)
    ):
        results = run_isomorphism_study(
            nets,
            shapes,
            quick=args.quick,
            frames=args.frames,
            say=say,
            damping=args.damping,
            dynamics_fix=args.dynamics_fix,
            on_shape=done.append,
        )
    print(markdown_table(results))
    _write_json(args.json, to_json(results))
    return 0


def _add_isomorphism(sub: argparse._SubParsersAction) -> None:
    iso = sub.add_parser(
        "isomorphism",
        help="T-trained and beam-trained nets on shapes with the T's domain graph"
        " (the paper's Figs. 9-11)",
        formatter_class=HELP,
        description="Static and dynamic errors against full Neo-Hookean FEM of linear FEM"
        " and two nets on generated shapes, each checked for a domain graph isomorphic"
        " to the training T's (nnwarp.evaluate.isomorphism).",
    )
    iso.add_argument(
        "--t-net", default=None, help="T net: a file or a shipped net; default neo-hookean-T"
    )
    iso.add_argument(
        "--beam-net", default=None, help="beam net: a file or a shipped net; default neo-hookean"
    )
    iso.add_argument(
        "--shapes",
        default=None,
        help="KIND:AxBxC list, e.g. T:30x5x5,Y:30x5x5 (default: T, Y, arrow, cross at"
        " 30x5x5, or 12x2x2 with --quick)",
    )
    iso.add_argument("--frames", type=int, default=None, help="dynamic frames (300; quick 10)")
    iso.add_argument("--quick", action="store_true", help="one field, two magnitudes, tiny shapes")
    iso.add_argument(
        "--damping",
        default=defaults.REFERENCE_DAMPING,
        choices=("rest", "tangent"),
        help="full FEM's damping stiffness in the dynamic runs: the step's tangent"
        " (rotation invariant, as VegaFEM's implicit Newmark), or rest K0 (damps a turning"
        " arm as strain)",
    )
    iso.add_argument(
        "--dynamics-fix",
        default="auto",
        choices=DYNAMICS_FIX_CHOICES,
        help=f"NNWarp's correction of its linear dynamics (auto: {DEFAULT_FIX}; none: the"
        " paper's NNWarp)",
    )
    iso.add_argument("--json", default=None, help="write the results to this JSON file")
    iso.add_argument("--quiet", action="store_true", help="no progress lines")
    iso.set_defaults(
        func=_isomorphism, outputs={"json": "file"}, inputs={"t_net": (), "beam_net": ()}
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nnwarp",
        formatter_class=HELP,
        description="Fast nonlinear deformable bodies by neural-network warping of linear FEM.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="run the demo and write its outputs", formatter_class=HELP)
    d.add_argument("--out", default="out", help="output folder")
    d.add_argument("--quick", action="store_true", help="a small, fast version")
    d.set_defaults(func=_demo, outputs={"out": "folder"})

    m = sub.add_parser("mesh", help="mesh tools", formatter_class=HELP)
    msub = m.add_subparsers(dest="mesh_command", required=True)
    mi = msub.add_parser("info", help="print a mesh's sizes", formatter_class=HELP)
    mi.add_argument("mesh", help="mesh file (.node/.ele basename, .veg, .msh, .mesh, .vtu, ...)")
    mi.set_defaults(func=_mesh_info)
    mc = msub.add_parser("convert", help="convert a tet mesh", formatter_class=HELP)
    mc.add_argument("mesh")
    mc.add_argument("out", help="output file (.vtu, .msh, .node)")
    mc.set_defaults(func=_mesh_convert)
    mt = msub.add_parser(
        "tetrahedralize",
        help="surface -> valid tets (TetGen, else fTetWild)",
        formatter_class=HELP,
        description="Tetrahedralize an OBJ/OFF/STL/PLY surface (nnwarp.mesh.tetrahedralize):"
        " decimated first when much finer than the target, TetGen where the surface is"
        " closed and manifold and its output valid, fTetWild otherwise; every tet is checked"
        " for positive volume before the file is written.",
    )
    mt.add_argument("surface", help=".obj, .off, .stl or .ply surface (or a .gz of one)")
    mt.add_argument("out", help=".vtu, .vtk, .msh or .node output")
    size = mt.add_mutually_exclusive_group()
    size.add_argument("--target-tets", type=int, default=None, help="about this many tets")
    size.add_argument("--edge-length", type=float, default=None, help="mean tet edge length")
    size.add_argument(
        "--max-volume", type=float, default=None, help="TetGen only: largest tet volume"
    )
    mt.add_argument(
        "--min-ratio", type=float, default=None, help="TetGen's radius-edge bound (default 1.5)"
    )
    mt.add_argument(
        "--mesher",
        choices=("auto", "tetgen", "ftetwild"),
        default="auto",
        help="auto: TetGen, else fTetWild where TetGen fails",
    )
    mt.add_argument("--quiet", action="store_true", help="no progress lines")
    mt.set_defaults(func=_mesh_tetrahedralize)
    _add_mesh_domains(msub)

    da = sub.add_parser("data", help="training data", formatter_class=HELP)
    dsub = da.add_subparsers(dest="data_command", required=True)
    g = dsub.add_parser(
        "generate", help="generate (or resume) a training set", formatter_class=HELP
    )
    g.add_argument(
        "--material",
        default="neo-hookean",
        choices=["corotational", "stvk", "neo-hookean"],
        help="full FEM's material of the poses (the net's)",
    )
    g.add_argument(
        "--poses",
        type=int,
        default=2800,
        help="number of poses wanted: ceil(POSES / STEPS) force fields of up to STEPS poses"
        " each; a field's ramp ends early once a pose passes --max-displacement, so fewer"
        " may come out (the summary says how many and why)",
    )
    g.add_argument("--out", required=True, help="dataset folder")
    g.add_argument(
        "--mesh", default="beam", help='training mesh file, or "beam" for the generated box beam'
    )
    g.add_argument(
        "--anchors",
        default=None,
        help="anchor DOF file (authors' format) or a predicate like 'x > 2.9' (default: the"
        " mesh's <mesh>.constraint.txt beside it, else 'x > 2.9')",
    )
    g.add_argument("--workers", type=int, default=None, help="local worker processes (default: 1)")
    g.add_argument(
        "--dask-scheduler",
        default=None,
        help="Dask scheduler address (tcp://host:port): its workers run the fields"
        " (default: none, local processes)",
    )
    g.add_argument("--seed", type=int, default=0, help="seed: the generation's only randomness")
    g.add_argument("--steps", type=int, default=20, help="poses per force field at most")
    g.add_argument("--young", type=float, default=TRAINING_YOUNG, help="Young's modulus, Pa")
    g.add_argument(
        "--max-displacement",
        type=float,
        default=2.0,
        help="cap of max |u| on the unit-sphere-scaled model",
    )
    g.add_argument("--poisson-min", type=float, default=0.2, help="smallest Poisson's ratio drawn")
    g.add_argument("--poisson-max", type=float, default=0.45, help="largest Poisson's ratio drawn")
    g.add_argument(
        "--circular-fraction",
        type=float,
        default=0.2,
        help="share of the force fields that are circular (the others directional)",
    )
    g.add_argument(
        "--directions",
        choices=("octant", "sphere", "tension"),
        default="octant",
        help="force directions: the paper's octant, the whole sphere (bodies anchored"
        " otherwise than the training beam meet loads from every side), or within 30"
        " degrees of the direction away from the anchors (tension)",
    )
    g.add_argument(
        "--linear-pose",
        choices=("lagged", "fixed-point"),
        default="lagged",
        help="each pose's linear displacement: K a = R(a_prev)^T f with the previous pose's"
        " rotations (the paper's), or the fixed point a = K^-1 R(a)^T f that static NNWarp"
        " warps (stable when a slender body is pulled along its axis)",
    )
    g.add_argument("--fields-per-shard", type=int, default=4, help="force fields per shard file")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(
        func=_data_generate, outputs={"out": "folder"}, inputs={"mesh": (), "anchors": ()}
    )

    t = sub.add_parser("train", help="train a net on a dataset", formatter_class=HELP)
    t.add_argument("data", nargs="+", help="dataset folder(s); several are pooled (one material)")
    t.add_argument("--out", required=True, help="net file to write (.npz)")
    t.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=None,
        help="hidden layer widths (default: the paper's for the material)",
    )
    t.add_argument("--epochs", type=int, default=10, help="passes over the training poses")
    t.add_argument("--lr", type=float, default=1e-3, help="Adam's learning rate")
    t.add_argument("--batch-size", type=int, default=1024, help="per-node samples per Adam step")
    t.add_argument("--seed", type=int, default=0, help="seed of the weights and the shuffling")
    t.add_argument(
        "--force",
        action="store_true",
        help="write the net even if its validation error is not below the zero net's",
    )
    t.add_argument(
        "--restart",
        action="store_true",
        help="ignore an interrupted run's checkpoint (net.checkpoint.npz beside --out net.npz)"
        " and start from epoch 1",
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_train)

    ev = sub.add_parser("evaluate", help="accuracy of a net against full FEM", formatter_class=HELP)
    ev.add_argument(
        "--net",
        default=None,
        help=f"net file (.npz) or a shipped net ({NET_NAMES}); default: the shipped net of"
        " --material",
    )
    ev.add_argument(
        "--material",
        default=None,
        type=canonical_material,
        help="the shipped net of this material, when no --net is given (default: neo-hookean)",
    )
    ev.add_argument(
        "--dataset",
        default=None,
        help="the net's dataset folder (test split and beam mesh); a warning says when it is"
        " not one the net was trained on (by the net's dataset_checksum)",
    )
    ev.add_argument("--out", default="out/evaluate", help="folder for renders and plots")
    ev.add_argument("--json", default=None, help="write all results to this JSON file")
    ev.add_argument("--quick", action="store_true", help="a small, fast version (no trajectory)")
    ev.add_argument(
        "--generalization",
        action="store_true",
        help="also the generalization suite (static equilibria on other models, anchor"
        " layouts, loads and deformation levels; minutes, or seconds with --quick)",
    )
    ev.add_argument("--quiet", action="store_true", help="no progress lines")
    ev.set_defaults(func=_evaluate, outputs={"json": "file", "out": "folder"}, inputs={"net": ()})

    ex = sub.add_parser(
        "extrapolation",
        help="NNWarp beyond its training coverage (the paper's Figs. 18-19)",
        formatter_class=HELP,
    )
    ex.add_argument("--out", default="out/extrapolation", help="folder for the plots")
    ex.add_argument("--json", default=None, help="write the results to this JSON file")
    ex.add_argument("--quick", action="store_true", help="fewer magnitudes and directions")
    ex.set_defaults(func=_extrapolation, outputs={"json": "file", "out": "folder"})

    co = sub.add_parser(
        "compare", help="NNWarp against warping baselines and full FEM", formatter_class=HELP
    )
    co.add_argument("mesh", help='tet mesh file, "beam", or a beam shape (tapered, bent, T, ...)')
    co.add_argument(
        "--anchors",
        default=None,
        help="anchor DOF file or predicate like 'x > 2.9' (default: <mesh>.constraint.txt,"
        " or a beam's +x end)",
    )
    co.add_argument(
        "--methods",
        default="linear,modal,rotation-strain,corotational,nnwarp,full",
        help="comma-separated methods; full FEM (the reference) always runs",
    )
    co.add_argument(
        "--material",
        default=defaults.MATERIAL,
        type=canonical_material,
        help="material of full FEM and the net",
    )
    co.add_argument(
        "--net",
        default=None,
        help="NNWarp's net: a file (.npz), a shipped net by name (" + NET_NAMES + "),"
        " 'shipped' (the material's shipped net), or 'auto': the nnwarp row is chosen"
        " among the beam net, the family net and, in a"
        " static comparison with --domains or a *.domains.txt for the mesh beside it,"
        " substructured NNWarp, by the smallest error estimate of their static poses"
        " (default: auto with --static on a mesh that is not a beam, else shipped)",
    )
    co.add_argument(
        "--choose-by",
        default=None,
        choices=("estimate", "potential", "residual"),
        help="what --net auto minimizes over its candidates' static poses (default: estimate)",
    )
    co.add_argument(
        "--net-dtype",
        default="float32",
        choices=("float32", "float64"),
        help="precision of NNWarp's net (float32: the fast path, ~1e-7 relative)",
    )
    co.add_argument(
        "--frames", type=int, default=None, help="frames of the run, not --static (default: 100)"
    )
    co.add_argument("--dt", type=float, default=defaults.DT, help="time step, s")
    co.add_argument("--integrator", default=defaults.INTEGRATOR, help="implicit-euler or newmark")
    co.add_argument("--young", type=float, default=defaults.YOUNG, help="Young's modulus, Pa")
    co.add_argument("--poisson", type=float, default=defaults.POISSON, help="Poisson's ratio")
    co.add_argument("--density", type=float, default=defaults.DENSITY, help="kg/m^3")
    co.add_argument("--rayleigh", default=",".join(map(str, defaults.RAYLEIGH)), help="alpha,beta")
    co.add_argument(
        "--damping",
        default=defaults.REFERENCE_DAMPING,
        choices=("rest", "tangent"),
        help="stiffness in full and co-rotational FEM's Rayleigh damping: the tangent at"
        " each step (rotation invariant, as VegaFEM's implicit Newmark), or rest K0",
    )
    co.add_argument(
        "--gravity",
        default=None,
        help="gravity acceleration x,y,z (default: " + ",".join(map(str, defaults.GRAVITY)) + ")",
    )
    co.add_argument(
        "--direction", default=None, help="x,y,z of a uniform body force instead of gravity"
    )
    co.add_argument(
        "--magnitude", type=float, default=1.0, help="that force per unit volume, N/m^3"
    )
    co.add_argument(
        "--static",
        action="store_true",
        help="compare each method's equilibrium under the load instead of a run",
    )
    co.add_argument(
        "--timing-frames",
        type=int,
        default=None,
        help="with --static: frames stepped per method for its frame time (default: 20)",
    )
    co.add_argument(
        "--refine",
        type=_count,
        default=0,
        help="quasi-Newton iterations refining NNWarp's steps (or static pose) toward the"
        " material's solution; the nnwarp row is then the refined one",
    )
    co.add_argument(
        "--domains",
        default=None,
        help="also run NNWarp substructured on these domains (a *.domains.txt file, or"
        " 'auto': CoACD); its static pose is settled by its own damped dynamics",
    )
    co.add_argument(
        "--workers", type=int, choices=(1, 2), default=1, help="processes of the substructured row"
    )
    co.add_argument(
        "--dynamics-fix",
        default="auto",
        choices=DYNAMICS_FIX_CHOICES,
        help=f"NNWarp's correction of its linear dynamics: auto (the default: {DEFAULT_FIX},"
        " the warped body's kinetic energy carried with the mass s^p M, p from the load's"
        " turn), none (the paper's NNWarp), warp-energy (p = 1), warp-energy-sqrt (p ="
        " 0.5), warp-inertia (the warp's kinetic-energy ratio scales the linear model's"
        " inertia and damping), rayleigh (the damping only)",
    )
    co.add_argument(
        "--resolution", default=None, help="stem cells of a generated beam (default 24,4,4)"
    )
    co.add_argument("--json", default=None, help="write the results to this JSON file")
    co.add_argument(
        "--out",
        default=None,
        help="folder for the table, bar chart and renders; it also keeps full FEM's reference"
        " (full-<key>.npz), which a later compare with the same mesh, anchors, load, material"
        " and stepping reuses instead of solving again",
    )
    co.add_argument("--quiet", action="store_true", help="no progress lines")
    co.set_defaults(
        func=_compare,
        outputs={"json": "file", "out": "folder"},
        inputs={"anchors": (), "domains": ("auto",), "net": ("auto", "shipped")},
    )

    be = sub.add_parser("bench", help="the paper's Table 1 timings", formatter_class=HELP)
    be.add_argument(
        "--models", default="beam,dragon,armadillo", help="comma-separated models timed"
    )
    be.add_argument(
        "--frames",
        type=int,
        default=100,
        help="NNWarp frames timed per model (after 30 warm-up frames)",
    )
    be.add_argument("--authors", default=None, help="folder of the authors' meshes")
    be.add_argument(
        "--workers",
        type=int,
        choices=(1, 2),
        default=None,
        help="processes of the substructured runs (dragon, armadillo; default 2)",
    )
    be.add_argument("--no-substructured", action="store_true", help="skip the substructured runs")
    be.add_argument(
        "--net-dtype",
        default="float32",
        choices=("float32", "float64"),
        help="the net's precision: float32 (the fast path, as benchmarks/runtime.py) or float64",
    )
    be.add_argument("--json", default=None, help="write the rows to this JSON file")
    be.add_argument("--quiet", action="store_true", help="no progress lines")
    be.set_defaults(func=_bench, outputs={"json": "file"})

    _add_simulate(sub)
    _add_solve(sub)
    _add_isomorphism(sub)

    re_ = sub.add_parser(
        "render", help="render written frames to a PNG or GIF (pyvista)", formatter_class=HELP
    )
    re_.add_argument("frames", help="a PVD index (all frames) or one VTU frame")
    re_.add_argument(
        "--out",
        required=True,
        help="image: .png (the last frame), .gif or .mp4 (at most 100 frames: every k-th and"
        " the last, at the series' speed within 1 to 30 fps)",
    )
    re_.add_argument("--field", default="displacement", help="displacement point field")
    re_.add_argument(
        "--fps", type=float, default=None, help="GIF frame rate (default: from the frame times)"
    )
    re_.set_defaults(func=_render, outputs={"out": "file"})

    vi = sub.add_parser(
        "view",
        help="interactive viewer: drag a force on the model (polyscope)",
        formatter_class=HELP,
    )
    vi.add_argument(
        "mesh",
        help='tet mesh file, "beam", a beam shape (tapered, bent, T, ...), or a scene (.toml:'
        " its bodies, loads and colliders, drawn)",
    )
    vi.add_argument(
        "--anchors", default=None, help="anchor DOF file or predicate (default as in compare)"
    )
    vi.add_argument(
        "--net",
        default=None,
        help=f"net file (.npz) or a shipped net ({NET_NAMES}); default: that of --material",
    )
    vi.add_argument(
        "--material",
        default="neo-hookean",
        type=canonical_material,
        help="shipped net to use; a --net must be for it",
    )
    vi.add_argument("--young", type=float, default=defaults.YOUNG, help="Young's modulus, Pa")
    vi.add_argument("--poisson", type=float, default=defaults.POISSON, help="Poisson's ratio")
    vi.add_argument("--dt", type=float, default=defaults.DT, help="time step, s (implicit Euler)")
    vi.add_argument("--gravity", action="store_true", help="also apply gravity")
    vi.add_argument(
        "--pull",
        type=_finite_number,
        default=0.03,
        help="drag force per length / (young * edge length)",
    )
    vi.add_argument(
        "--screenshot",
        default=None,
        help="no window: write one headless (EGL) frame after a scripted pull, then exit",
    )
    vi.add_argument(
        "--frames", type=_positive, default=None, help="steps before the screenshot (default 30)"
    )
    vi.set_defaults(func=_view, outputs={"screenshot": "file"}, inputs={"anchors": (), "net": ()})
    return p


def _terminate(signum: int, frame: object) -> None:
    raise Terminated(f"signal {signum}")


_NEGATIVE_LIST = re.compile(r"^-(\d|\.\d)[^,]*(,[^,]*)+$")


def _negative_lists(argv: list[str]) -> list[str]:
    """``--gravity -9.81,0,0`` as ``--gravity=-9.81,0,0``: argparse takes a value that
    starts with '-' and is no plain number for an option, so a vector whose first
    component is negative needed the '=' form."""
    out: list[str] = []
    for token in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_LIST.match(token):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def _format_warning(message: Warning | str, *args: object, **kwargs: object) -> str:
    """A warning as the command line shows it: no source line, no code echo."""
    return f"nnwarp: warning: {message}\n"


def _stdout_is_a_pipe() -> bool:
    try:
        return stat.S_ISFIFO(os.fstat(sys.stdout.fileno()).st_mode)
    except (OSError, ValueError):  # no file descriptor (io.UnsupportedOperation is both)
        return False


def main(argv: list[str] | None = None) -> int:
    """Run one command: its exit status (2 on a bad input, 130/143 on Ctrl-C/SIGTERM).

    Warnings read ``nnwarp: warning: ...`` while it runs (``warnings.formatwarning`` is
    put back after); output piped into a reader that stops early (``| head``) ends the
    command quietly, with status 1, as Python's documentation advises for SIGPIPE."""
    formatwarning = warnings.formatwarning
    warnings.formatwarning = _format_warning
    try:
        try:
            return _main(argv)
        finally:
            warnings.formatwarning = formatwarning
            sys.stdout.flush()  # a closed pipe raises here, not at the interpreter's exit
    except BrokenPipeError:
        if not _stdout_is_a_pipe():  # some other pipe broke: not the reader going away
            raise
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # the final flush at exit writes nowhere
        return 1


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(_negative_lists(sys.argv[1:] if argv is None else list(argv)))
    # SIGTERM stops a command like Ctrl-C does: worker pools are stopped, finished work
    # is kept, and it says so (the default action would end the process silently).
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        _check_inputs(args)  # a missing input file is an error now, naming its option
        _check_outputs(args)  # a bad output path is an error now, not after the work
        return int(args.func(args) or 0)
    except NNWarpError as exc:
        print(f"nnwarp: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:  # an optional extra that is not installed
        hint = install_hint(exc)
        if hint is None:
            raise
        print(f"nnwarp: error: {hint}", file=sys.stderr)
        return 2
    except Terminated:
        print("nnwarp: terminated (SIGTERM); finished work is kept", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("nnwarp: interrupted; finished work is kept", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
