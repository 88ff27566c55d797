"""Sub-commands of the coordinator: the job service and what a user runs against it.

coordinator  the job service (`coordinator.service`): jobs queue, run, checkpoint, resume.
submit       send a job file to the running coordinator, show a live progress line, wait, and
             print the results folder (exit code 0 done, 1 failed or cancelled, 2 no farm).
run          the embedded default: start router, surrogate, two FE workers and the coordinator,
             submit the job, wait for it, stop them (their output goes to RUN/services.log).
report       the paper's figures and index.html for a results folder.
verify       the optimum of a run simulated with FE at every step (direct coupling via the farm)
             and with the surrogate: RMS differences and the jump height difference.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.cli import count


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("coordinator", parents=[common], help="run the job service")
    p.add_argument(
        "--state-dir",
        default=".fefarm",
        help="where the job book lives (resumed after a restart; default %(default)s)",
    )
    p.set_defaults(handler=_coordinator)

    for name, what in (("submit", "submit a job to the running farm and wait"),
                       ("run", "start a farm here, run one job, stop the farm")):  # fmt: skip
        p = sub.add_parser(name, parents=[common], help=what)
        p.add_argument("job", metavar="JOB.toml", help="job file")
        p.add_argument("--output", help="results folder (default: the job file's `output`)")
        p.add_argument("--json", action="store_true", help="end by printing result.json")
        if name == "submit":
            p.add_argument("--no-wait", action="store_true", help="print the job id and return")
            p.set_defaults(handler=_submit)
        else:
            p.add_argument("--workers", type=count(1), default=2, help="FE workers (%(default)s)")
            p.set_defaults(handler=_run)

    p = sub.add_parser("report", parents=[common], help="figures and index.html for a run")
    p.add_argument("run", metavar="RUN", help="results folder")
    p.set_defaults(handler=_report)

    p = sub.add_parser("verify", parents=[common], help="direct FE coupling vs surrogate")
    p.add_argument("run", metavar="RUN", help="results folder")
    p.add_argument("--workers", type=count(1), default=2, help="FE workers to start (%(default)s)")
    p.add_argument("--json", action="store_true", help="print verify.json")
    p.set_defaults(handler=_verify)


# each handler imports its module when it runs: `fefarm run` loads the FE model, the surrogate
# client and Zenoh (1.8 s on this machine against 0.3 s for this module), `fefarm --help` none


def _coordinator(args: argparse.Namespace) -> int:
    from coordinator.service import cmd_coordinator

    return cmd_coordinator(args)


def _submit(args: argparse.Namespace) -> int:
    from coordinator.client import submit_and_watch

    return submit_and_watch(args)


def _run(args: argparse.Namespace) -> int:
    from coordinator.embedded import run_embedded

    return run_embedded(args)


def _report(args: argparse.Namespace) -> int:
    from coordinator.report import make_report
    from coordinator.results import ResultsError

    try:
        written = make_report(Path(args.run))
    except ResultsError as e:
        print(f"fefarm report: {e}", file=sys.stderr)
        return 1
    for p in written:
        print(p)
    return 0


def _verify(args: argparse.Namespace) -> int:
    from coordinator.embedded import verify_embedded

    return verify_embedded(args)
