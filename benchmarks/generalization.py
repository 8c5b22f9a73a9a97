"""The generalization suite: every method's static equilibrium against full FEM on models,
anchor layouts, loads and deformation levels the shipped net was not trained on (see
`nnwarp.evaluate.generalization`).

Prints the goals over every case and over the cases where the load does not buckle the
body (`nnwarp.sim.stability`, per case in the JSON: full.buckles, full.load_factor,
full.reason), the per-level summaries and one row per case; writes per-node error
pictures of the five worst NNWarp cases into --out.

    python benchmarks/generalization.py [--quick] [--json FILE] [--out DIR]
        [--loads gravity,+x,...] [--levels 0.05,0.1,0.25] [--refine K] [--corotational]
        [--substructured] [--meshes DIR] [--models NAME,...] [--family-net FILE]
        [--refine-shift C] [--no-refine-scale] [--resume]

--models names models or groups of the suite (`nnwarp.evaluate.generalization.models`,
read from --meshes, the folder holding nnwarp-authors/ and classic/; --quick has its own
small set); --loads names `LOADS`; --levels are linear elasticity's largest displacement
as a share of the model's diagonal (each > 0). --family-net FILE puts another
family-trained net (a file of `nnwarp train`) in the family, chosen and substructured
rows instead of the shipped ``neo-hookean-family``, to compare a candidate against it on
the same cases.

Ctrl-C or SIGTERM ends the run with the cases done so far in --json (marked
"interrupted", with their summary). ``--resume`` runs the same command again without
the cases its --json already holds: the file records the run's settings, and one of
other settings (models, loads, levels, methods, refinement, family net by its SHA-256)
is refused, naming what differs. The pictures of --out are drawn from the cases this
run computed (a resumed case keeps no poses).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import hashlib
import json
import sys
import time
from pathlib import Path

from common import (
    Figures,
    add_json_option,
    add_suite_options,
    count,
    number,
    parser,
    run,
    suite_models,
)
from nnwarp.evaluate.generalization import (
    METHODS,
    case_key,
    markdown,
    models,
    render_worst,
    resumed_rows,
    run_suite,
    summarize,
    to_json,
)
from nnwarp.files import check_output_folder
from nnwarp.nn.netfile import load_net
from nnwarp.sim.refine import RefineOptions


def main() -> None:
    """Run the suite and print its tables."""
    p = parser(__doc__)
    p.add_argument("--quick", action="store_true", help="small models, three loads, two levels")
    add_json_option(p, "the cases and summary")
    p.add_argument("--out", default=None, help="folder for the worst cases' pictures")
    add_suite_options(p, models=None, quick=True)
    p.add_argument("--refine", type=count(1), default=10, help="iterations of the refined row")
    p.add_argument(
        "--refine-shift",
        type=number(0.0),
        default=RefineOptions.shift,
        help="c of the refinement's mass shift c lambda_1 (`RefineOptions.shift`)",
    )
    p.add_argument(
        "--no-refine-scale",
        action="store_true",
        help="the refinement's initial inverse Hessian unscaled (`RefineOptions.scale`)",
    )
    p.add_argument("--corotational", action="store_true", help="also co-rotational FEM (slow)")
    p.add_argument(
        "--substructured",
        action="store_true",
        help="also NNWarp substructured on the models' domains, settled (slow)",
    )
    p.add_argument(
        "--family-net",
        default=None,
        help="net file of the family, chosen and substructured rows (default the shipped"
        " neo-hookean-family)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the cases the --json file of an interrupted run of the same settings"
        " holds, and run only the others",
    )
    args = p.parse_args()
    if args.resume and not args.json:
        p.error("--resume takes the cases done from the --json file: give --json FILE")
    out = check_output_folder(args.out, "--out") if args.out else None
    family_net = (
        load_net(args.family_net, expect_material="neo-hookean") if args.family_net else None
    )
    only = None
    if args.models:
        known = models(Path(args.meshes), args.quick)
        chosen = suite_models(p, known, args.models, " of --quick" if args.quick else "")
        only = [m.name for m in chosen]
    skip = {"corotational": not args.corotational, "substructured": not args.substructured}
    methods = [m for m in METHODS if not skip.get(m, False)]
    settings = {
        "quick": args.quick,
        "models": only,
        "loads": args.loads,
        "levels": list(args.levels),
        "methods": methods,
        "refine": args.refine,
        "refine_shift": args.refine_shift,
        "refine_scale": not args.no_refine_scale,
        "meshes": str(Path(args.meshes).resolve()),
        "family_net_sha256": _sha256(args.family_net) if args.family_net else None,
    }
    earlier = _earlier_cases(p, args.json, settings) if args.resume else []
    done: list[dict] = []

    def kept() -> list[dict]:
        """The cases done: this run's, and the earlier run's it has not reached yet."""
        seen = {case_key(c) for c in done}
        return done + [c for c in earlier if case_key(c) not in seen]

    t0 = time.perf_counter()
    report = Figures(
        "generalization",
        args.json,
        seconds=lambda: time.perf_counter() - t0,
        family_net=args.family_net or "neo-hookean-family (shipped)",
        settings=settings,
        cases=kept,
        summary=lambda: summarize(kept()) if kept() else {},
        done=lambda: bool(done),  # a case of this run (an earlier run's are in the file)
    )
    result = run_suite(
        Path(args.meshes),
        quick=args.quick,
        loads=args.loads,
        levels=tuple(args.levels),
        methods=methods,
        refine=RefineOptions(args.refine, shift=args.refine_shift, scale=not args.no_refine_scale),
        only=only,
        family_net=family_net,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
        on_case=done.append,
        done=earlier,
    )
    seconds = time.perf_counter() - t0
    print(markdown(result))
    resumed = f" ({len(earlier)} of them from the earlier run)" if earlier else ""
    print(f"\n{len(result['cases'])} cases{resumed} in {seconds:.0f} s")
    if out is not None:
        for path in render_worst(result, Path(args.meshes), args.quick, out):
            print(f"wrote {path}")
    report.write(seconds=seconds, **to_json(result))


def _sha256(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _earlier_cases(p, path: str, settings: dict) -> list[dict]:  # noqa: ANN001 - a parser
    """The cases of the earlier run in ``path`` with these settings (none if there is no
    file yet); a file of another benchmark or of other settings is a usage error."""
    file = Path(path)
    if not file.exists():
        print(f"--resume: no {file} yet: every case is run", file=sys.stderr)
        return []
    try:
        data = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        p.error(f"--resume: {file} is not a JSON file of this benchmark ({exc})")
    if not isinstance(data, dict) or data.get("benchmark") != "generalization":
        p.error(f"--resume: {file} is not a file of benchmarks/generalization.py")
    before = data.get("settings")
    if not isinstance(before, dict):
        p.error(f"--resume: {file} records no settings (a run older than --resume)")
    differ = [k for k in settings if before.get(k) != settings[k]]
    if differ:
        said = "; ".join(f"{k}: {before.get(k)!r} then, {settings[k]!r} now" for k in differ)
        p.error(f"--resume: {file} is a run of other settings ({said})")
    cases = data.get("cases") or []
    print(f"--resume: {len(cases)} case(s) done in {file}", file=sys.stderr)
    return resumed_rows(cases)


if __name__ == "__main__":
    run(main)
