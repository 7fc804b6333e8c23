"""The ``flexarm`` command line: run the study's tasks, print what is used.

flexarm run [all|task0|...] [--out DIR] [--params-set N] [--quick]
flexarm info
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flexarm_drake.params import DEFAULT_PARAMETER_SET, ArmParameters
from flexarm_drake.tasks import TASKS, run_task


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flexarm",
        description="Optimal control study of the flexible two-link arm, in Drake.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run one task of the study, or all of them")
    run.add_argument(
        "task",
        nargs="?",
        default="all",
        choices=["all", *TASKS],
        help="which task to run (default: all, in order)",
    )
    run.add_argument(
        "--out",
        type=Path,
        default=Path("outputs"),
        help="folder that receives the results (default: outputs)",
    )
    run.add_argument(
        "--params-set",
        type=int,
        default=DEFAULT_PARAMETER_SET,
        choices=[1, 2, 3],
        help="parameter set of the seed report's table (default: 3)",
    )
    run.add_argument(
        "--quick",
        action="store_true",
        help="a reduced configuration (shorter runs, fewer scenarios) for smoke tests",
    )
    commands.add_parser("info", help="print the parameters, equilibria and versions used")
    return parser


def _info() -> int:
    import pydrake

    from flexarm_drake import __version__
    from flexarm_drake.equilibria import equilibrium

    params = ArmParameters()
    print(f"flexarm-drake {__version__}, Drake {getattr(pydrake, '__version__', 'unknown')}")
    print(f"parameters (set {DEFAULT_PARAMETER_SET}):")
    for name, value in params.as_dict().items():
        print(f"  {name:>3} = {value:g}")
    print("equilibria with the second link hanging down (theta2 = -theta1):")
    for degrees in (-60, -30, 0, 45, 60, 90):
        _, u_eq = equilibrium(degrees * 3.141592653589793 / 180.0, params)
        print(f"  theta1 = {degrees:>4} deg: u = {u_eq[0]:+9.4f} N m")
    return 0


def _run(args) -> int:
    params = ArmParameters.from_set(args.params_set)
    names = list(TASKS) if args.task == "all" else [args.task]
    results = []
    for name in names:
        print(f"[{name}] running", flush=True)
        result = run_task(name, args.out, params=params, quick=args.quick)
        results.append(result)
        print(f"[{name}] {result.status} ({result.wall_time_s:.2f} s)", flush=True)
    print()
    print(f"{'task':<8} {'status':<6} {'wall [s]':>9}  key metric")
    for result in results:
        flag = "ok" if result.ok else "FAILED"
        print(f"{result.name:<8} {flag:<6} {result.wall_time_s:>9.2f}  {result.key_metric}")
    failed = [r for r in results if not r.ok]
    if failed:
        print(f"flexarm: {failed[0].name} failed: {failed[0].status}", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    """Entry point of the ``flexarm`` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "info":
            return _info()
        return _run(args)
    except ValueError as error:
        print(f"flexarm: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
