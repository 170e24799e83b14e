"""``jaxplan experiment list|run``: run TOML experiment configs (see :mod:`jaxplan.experiments`)."""

from __future__ import annotations

from pathlib import Path

from ..errors import JaxplanError
from .args import input_path, not_a_file, output_dir

#: Where ``list`` looks for configs and ``run`` writes by default (relative to the current folder).
CONFIG_DIR = Path("experiments") / "configs"
RESULTS_DIR = Path("experiments") / "results"
#: What ``run --out DIR`` writes there (one folder per config: :func:`jaxplan.experiments.runner.run_config`,
#: its rows, table and the kinds' figures), for the file checks of :mod:`jaxplan.cli.args`.
OUT_CONTENTS = ("*/results.jsonl", "*/table.md", "*/*.png", "*/*.pdf", "*/*.svg")


def cmd_list(args) -> int:
    from ..experiments.kinds import KINDS, get_kind
    from ..experiments.runner import ResultStore, latest
    from ..experiments.schema import load_config

    print("kinds:")
    for name in KINDS:
        mod = get_kind(name)
        doc = (mod.__doc__ or "").strip().splitlines()[0]
        print(f"  {name:8s} {doc}")
        print(f"           keys: {', '.join(mod.Params.model_fields)}")
    files = [Path(c) for c in args.configs] or sorted(Path(args.dir).glob("*.toml"))
    print(f"configs ({args.dir if not args.configs else 'given'}):" if files else f"no configs in {args.dir}")
    for f in files:
        cfg = load_config(f)
        have = latest(ResultStore(Path(args.out) / cfg.name / "results.jsonl").load())
        done = sum(1 for c in cfg.cases if c.hash in have and have[c.hash]["status"] == "ok")
        failed = sum(1 for c in cfg.cases if c.hash in have and have[c.hash]["status"] != "ok")
        print(f"  {str(f):45s} {cfg.name:22s} kind {cfg.kind:8s} {len(cfg.cases):3d} cases, {done} done"
              + (f", {failed} failed" if failed else ""))
    return 0


def cmd_run(args) -> int:
    from .._atomic import check_destination
    from ..experiments.runner import RayBackend, run_config
    from ..experiments.schema import load_config

    if args.num_cpus is not None and args.num_cpus < 1:
        raise JaxplanError(f"--num-cpus must be a positive number of CPUs, got {args.num_cpus}")
    configs = [load_config(c) for c in args.configs]  # every config is validated before anything runs
    names = [c.name for c in configs]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise JaxplanError(f"two configs have the same name {sorted(dup)[0]!r}: their rows would mix")
    out = check_destination(args.out, "dir", flag="--out")
    for cfg in configs:  # each config's folder and its files, before any case runs
        folder = check_destination(out / cfg.name, "dir", flag=f"--out (folder of config {cfg.name!r})")
        for name in ("results.jsonl", "table.md"):
            if (folder / name).is_dir():
                raise JaxplanError(f"--out: {folder / name} is a folder, not a file")
    backend = None
    if args.ray is not None:
        backend = RayBackend(address=args.ray or None, num_cpus=args.num_cpus, verbose=args.verbose).check()
    total = 0
    for cfg in configs:
        res = run_config(cfg, out, backend=backend, retry_errors=args.retry_errors, progress=not args.quiet)
        total += res["errors"]
        print(f"{cfg.name}: {res['cases']} cases, {res['skipped']} already done, {res['ran']} run "
              f"({res['errors']} failed) in {res['time_s']:.1f} s -> {res['folder']}/table.md")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("experiment", help="run TOML experiment configs (the paper's analyses), resumable",
                       description="Scripted experiments: each config (experiments/configs/*.toml) names a kind, "
                                   "a grid (every list is swept) and the paper's reference figures; each case "
                                   "gives one row of OUT/<name>/results.jsonl, then table.md and figures.")
    s = p.add_subparsers(dest="experiment_command", metavar="ACTION")
    s.required = True
    ls = s.add_parser("list", help="the kinds and the configs (with how many cases are done)")
    input_path(ls.add_argument("configs", nargs="*", metavar="CONFIG", help="configs to list (default: all in --dir)"))
    input_path(ls.add_argument("--dir", default=str(CONFIG_DIR), help=f"config folder (default {CONFIG_DIR})"))
    input_path(ls.add_argument("--out", default=str(RESULTS_DIR), help=f"results folder (default {RESULTS_DIR})"))
    ls.set_defaults(func=cmd_list)
    r = s.add_parser("run", help="run configs: missing cases only, then redraw table.md and figures")
    input_path(r.add_argument("configs", nargs="+", metavar="CONFIG", help="TOML config file(s)"))
    output_dir(r.add_argument("--out", default=str(RESULTS_DIR), help=f"results folder (default {RESULTS_DIR}); "
                              "rows go to OUT/<name>/results.jsonl"), OUT_CONTENTS)
    not_a_file(r.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the batches as Ray tasks: a local Ray on this machine's cores, or join ADDRESS "
                        "(needs the cluster extra: pip install -e '.[cluster]')"))
    r.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all cores)")
    r.add_argument("--verbose", action="store_true", help="let Ray's own log lines through to stderr")
    r.add_argument("--retry-errors", action="store_true", help="rerun the cases whose row records an error")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)


