"""The ``flexarm`` command line: ``flexarm run [TASK]`` runs tasks of the study,
``flexarm info`` prints the parameters, equilibria and versions used.

Exit codes: 0 success; 1 a task failed; 2 bad arguments or configuration; 130 / 143
interrupted by SIGINT (Ctrl-C) / SIGTERM. A failure leaves the previous outputs
untouched, nothing behind, and prints one line, "flexarm: <reason>", on stderr.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from flexarm_drake.model.params import DEFAULT_PARAMETER_SET, ArmParameters
from flexarm_drake.study import progress
from flexarm_drake.study.config import QUICK_STUDY_FILE, check_config, load_config
from flexarm_drake.study.runner import Terminated, run_study
from flexarm_drake.study.tasks import TASKS


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flexarm", description="Optimal control study of the flexible two-link arm, in Drake."
    )
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser(
        "run",
        help="run one task of the study, or all of them",
        description=(
            "Run tasks of the study into an output folder. The outputs are replaced only "
            "when every task succeeds; `run all` also writes report.html and metrics.json."
        ),
    )
    run.add_argument(
        "task",
        nargs="?",
        default="all",
        choices=["all", *TASKS],
        help="which task to run (default: all, in order: " + ", ".join(TASKS) + ")",
    )
    run.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help=(
            "TOML file overriding any subset of the study configuration (the shipped "
            "flexarm_drake/study/default_study.toml holds the report's values)"
        ),
    )
    run.add_argument(
        "--out",
        type=Path,
        default=Path("outputs"),
        metavar="DIR",
        help="folder that receives the results (default: outputs)",
    )
    info = commands.add_parser("info", help="print the parameters, equilibria and versions used")
    default = DEFAULT_PARAMETER_SET
    for command, value, shown in (
        (run, None, f"the configuration's, {default}"),
        (info, default, default),
    ):
        command.add_argument(
            "--params-set",
            type=int,
            default=value,
            choices=[1, 2, 3],
            help=f"parameter set of the report's table (default: {shown})",
        )
    run.add_argument(
        "--quick",
        action="store_true",
        help=(
            f"overlay the shipped flexarm_drake/study/{QUICK_STUDY_FILE} on the defaults "
            "(shorter runs, fewer scenarios) for smoke tests; --config overlays it"
        ),
    )
    run.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help=(
            "run Task 6's draws on the existing Dask cluster of this scheduler (sets "
            "task6.scheduler; default: a local cluster, one worker process per core)"
        ),
    )
    return parser


def _info(args: argparse.Namespace) -> int:
    from importlib import metadata

    from flexarm_drake import __version__
    from flexarm_drake.model.equilibria import equilibrium

    params = ArmParameters.from_set(args.params_set)
    print(f"flexarm-drake {__version__}, Drake {metadata.version('drake')}")
    print(f"parameters (set {args.params_set}):")
    for name, value in params.as_dict().items():
        print(f"  {name:>3} = {value:g}")
    print("equilibria with the second link hanging down (theta2 = -theta1):")
    for degrees in (-60, -30, 0, 45, 60, 90):
        _, u_eq = equilibrium(math.radians(degrees), params)
        print(f"  theta1 = {degrees:>4} deg: u = {u_eq[0]:+9.4f} N m")
    return 0


def _run(args: argparse.Namespace) -> int:
    config = load_config(args.config, params_set=args.params_set, quick=args.quick)
    if args.scheduler is not None:
        config["task6"]["scheduler"] = args.scheduler
        config = check_config(config)  # bad settings exit 2 before any task runs
    names = list(TASKS) if args.task == "all" else [args.task]
    reporter = progress.Progress(sys.stderr)
    outcome = run_study(names, args.out, config, quick=args.quick, reporter=reporter)
    print(f"\n{'task':<8} {'status':<7} {'wall [s]':>9}  key metric")
    for result in outcome.results:
        flag = "ok" if result.ok else "FAILED"
        print(f"{result.name:<8} {flag:<7} {result.wall_time_s:>9.2f}  {result.key_metric}")
    print(f"{'total':<8} {'':<7} {outcome.wall_time_s:>9.2f}")
    if (failure := outcome.failure) is not None:
        print(
            f"flexarm: {failure.name} failed: {failure.status}; {args.out} left unchanged",
            file=sys.stderr,
        )
        return 1
    if outcome.report is not None:
        print(f"report: {outcome.report}")
    return 0


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``flexarm`` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        if args.command == "info":
            return _info(args)
        return _run(args)
    except KeyboardInterrupt:
        print("flexarm: interrupted (SIGINT); outputs left unchanged", file=sys.stderr)
        return 128 + signal.SIGINT
    except Terminated:
        print("flexarm: terminated (SIGTERM); outputs left unchanged", file=sys.stderr)
        return 128 + signal.SIGTERM
    except (ValueError, OSError) as error:  # OSError: an unwritable folder, a full disk
        print(f"flexarm: {error}", file=sys.stderr)
        return 2 if isinstance(error, ValueError) else 1
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
