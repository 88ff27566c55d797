"""A farm of the command's own: `fefarm run` (router, surrogate, FE workers and coordinator for
one job, stopped after it) and `fefarm verify` (the run's optimum with direct FE coupling and
with the surrogate, on a farm over the run's database)."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import threading
from pathlib import Path

from coordinator.client import submit_and_watch
from coordinator.farm import surrogate_farm
from coordinator.jobfile import JobFileError, JobSpec, job_from_dict, load_job
from coordinator.results import read_json
from coordinator.verify import verify_run
from services.config import client_session
from services.keys import Keys
from services.runtime import one_blas_thread
from services.supervisor import ChildFailed, ChildSpec, Supervisor
from surrogate.dispatch import Dispatcher
from workers.foot import FootShape


def surrogate_args(spec: JobSpec, run: Path) -> list[str]:
    """`fefarm surrogate` options for a job's own farm; its database lives in RUN."""
    s = spec.surrogate
    return ["--db", str(run / "database.sqlite"), "--mesh", spec.model.fe_mesh,
            "--preset", s.preset, "--tol-force", repr(s.tol_force),
            "--tol-moment", repr(s.tol_moment), "--statistic", s.statistic,
            "--k-min", str(s.k_min), "--k-max", str(s.k_max)]  # fmt: skip


def worker_args(spec: JobSpec) -> list[str]:
    return ["--mesh", spec.model.fe_mesh]


def start_farm(sup, spec: JobSpec, run: Path, namespace: str, workers: int,
               coordinator: bool = True) -> str:  # fmt: skip
    """Router, surrogate (database in RUN), `workers` FE workers and the coordinator under the
    supervisor `sup`; returns the router endpoint."""
    router = sup.start(ChildSpec("router", ["router", "--listen", "tcp/127.0.0.1:0"]))
    endpoint = router.info["endpoints"][0]
    common = ["--connect", endpoint, "--namespace", namespace]
    sup.start(ChildSpec("surrogate", ["surrogate", *common, *surrogate_args(spec, run)],
                        restart=True))  # fmt: skip
    for i in range(workers):
        sup.start(ChildSpec(f"worker-{i + 1}", ["worker", *common, *worker_args(spec)],
                            restart=True))  # fmt: skip
    if coordinator:
        state = ["--state-dir", str(run / ".coordinator")]
        sup.start(ChildSpec("coordinator", ["coordinator", *common, *state], restart=True))
    return endpoint


def run_embedded(args: argparse.Namespace) -> int:
    """`fefarm run`: a farm of our own for one job; children's output goes to RUN/services.log."""
    try:
        spec = load_job(args.job)
    except JobFileError as e:
        print(f"fefarm run: {args.job}: {e}", file=sys.stderr)
        return 1
    run = (Path(args.output) if args.output else spec.output_dir).resolve()
    if (run / "result.json").exists():
        print(f"fefarm run: {run} already holds a finished run; pass --output", file=sys.stderr)
        return 1
    run.mkdir(parents=True, exist_ok=True)
    seed, db = spec.surrogate.seed_database, run / "database.sqlite"
    if seed and not db.exists():
        if not Path(seed).is_file():
            print(
                f"fefarm run: {args.job}: surrogate.seed_database: no file {seed}", file=sys.stderr
            )
            return 1
        shutil.copyfile(seed, db)
    with (run / "services.log").open("a") as log:
        sup = Supervisor(out=log, grace=10.0)
        stop = threading.Event()
        try:
            print(f"fefarm run: starting router, surrogate, {args.workers} workers, coordinator "
                  f"(log: {run / 'services.log'})", flush=True)  # fmt: skip
            endpoint = start_farm(sup, spec, run, args.namespace, args.workers)
            threading.Thread(target=_keep_alive, args=(sup, stop), daemon=True).start()
            args.connect, args.output = [endpoint], str(run)
            return submit_and_watch(args)
        except ChildFailed as e:
            print(f"fefarm run: {e} (see {run / 'services.log'})", file=sys.stderr)
            return 1
        finally:
            stop.set()
            sup.stop()


def _keep_alive(sup, stop: threading.Event) -> None:
    while not stop.wait(0.5):
        sup.poll()  # restarts a child that died


def verify_embedded(args: argparse.Namespace) -> int:
    """`fefarm verify RUN`: a farm on the run's database (or the one at --connect); the
    surrogate simulation through the surrogate service, the direct one on its FE workers."""
    one_blas_thread()  # the job's simulations run here: compute as its coordinator did

    run = Path(args.run).resolve()
    try:
        spec = job_from_dict(read_json(run / "job.json"))
        read_json(run / "result.json")
    except (OSError, ValueError) as e:
        print(f"fefarm verify: {e}", file=sys.stderr)
        return 1
    with (run / "services.log").open("a") as log:
        sup = Supervisor(out=log, grace=10.0)
        try:
            if not args.connect:
                args.connect = [start_farm(sup, spec, run, args.namespace, args.workers,
                                           coordinator=False)]  # fmt: skip
            model = FootShape.from_level(spec.model.fe_mesh)
            with client_session(args.connect, args.security) as session:
                keys = Keys(args.namespace)
                dispatcher = Dispatcher(session, keys, model.fingerprint)
                try:
                    farm = surrogate_farm(session, keys, spec, dispatcher)
                    out = verify_run(
                        run,
                        farm,
                        farm.direct,
                        progress=lambda s: print(f"fefarm verify: {s}", flush=True),
                    )
                finally:
                    dispatcher.close()
        except ChildFailed as e:
            print(f"fefarm verify: {e} (see {run / 'services.log'})", file=sys.stderr)
            return 1
        finally:
            sup.stop()
    print(
        f"jump height: FE {100 * out['jump_height_fe']:.3f} cm, surrogate "
        f"{100 * out['jump_height_surrogate']:.3f} cm, difference "
        f"{1e3 * out['jump_height_difference']:.3f} mm (paper: < 1 mm)"
    )
    for k, unit in (("force", "N"), ("moment", "N m"), ("peak_pressure", "Pa"),
                    ("peak_von_mises", "Pa")):  # fmt: skip
        print(
            f"RMS {k:15s} {out['rms'][k]:10.4g} {unit:4s} "
            f"({100 * out['rms_relative'][k]:.2f} % of peak {out['peak'][k]:.4g})"
        )
    print(
        f"direct FE: {out['fe_solves']} solves, {out['wall_time']['fe']:.1f} s; "
        f"surrogate: {out['wall_time']['surrogate']:.1f} s -> {run / 'verify.json'}"
    )
    if args.json:
        print(json.dumps(out, indent=2, sort_keys=True))
    return 0
