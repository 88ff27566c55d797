"""`fefarm coordinator`: the job service. Jobs queue and run one at a time on the farm.

Wire (keys from services.keys; bodies are msgpack maps, see services.codec):

    jobs/submit        {"job": TOML text, "output": absolute results folder}
                       -> {"job_id", "output", "queued": jobs ahead of it}
    jobs/<id>/status   {} -> {"job_id", "state", "output", "progress", "error"}
    jobs/<id>/result   {} -> result.json of a finished job (JobNotFinished otherwise)
    jobs/<id>/cancel   {} -> {"job_id", "state"}: a queued job is dropped, a running one stops
                       after the simulation batch in progress
    jobs/<id>/progress publications: {"job_id", "state", "phase", "iteration", "jump_height",
                       "fe_percent", "database_size", "elapsed", "calls", "max_iterations"}

States: queued -> running -> done | failed | cancelled. The job book (`--state-dir`) keeps every
job's record on disk; a coordinator that restarts puts the queued and running jobs back in the
queue, and a running job resumes from the checkpoint in its results folder.
"""

from __future__ import annotations

import argparse
import queue
import shutil
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.foot import FootLoads
from coordinator.job import Farm, JobCancelled, run_job
from coordinator.jobfile import JobFileError, JobSpec, load_job, parse_job
from coordinator.results import read_json, write_json
from services.codec import ENCODING, CodecError, SchemaError, pack, unpack
from services.keys import Keys
from services.rpc import Context, call
from services.runtime import Service, one_blas_thread

FINAL_STATES = ("done", "failed", "cancelled")


class JobNotFound(LookupError):
    """No job with this id in the coordinator's job book."""


class JobNotFinished(RuntimeError):
    """The job has no result yet (it is queued or running), or it failed or was cancelled."""


class JobBook:
    """Job records, persisted atomically in one JSON file, safe to use from several threads."""

    def __init__(self, path: Path):
        self.path = path
        self._lock = threading.Lock()
        self.jobs: dict[str, dict[str, Any]] = {}
        if path.exists():
            self.jobs = read_json(path)["jobs"]

    def _save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_json(self.path, {"jobs": self.jobs})

    def add(self, record: dict[str, Any]) -> None:
        with self._lock:
            self.jobs[record["job_id"]] = record
            self._save()

    def get(self, job_id: str) -> dict[str, Any]:
        with self._lock:
            if job_id not in self.jobs:
                raise JobNotFound(f"no job {job_id!r}")
            return dict(self.jobs[job_id])

    def update(self, job_id: str, persist: bool = True, **fields: Any) -> dict[str, Any]:
        with self._lock:
            self.jobs[job_id].update(fields)
            if persist:
                self._save()
            return dict(self.jobs[job_id])

    def unfinished(self) -> list[str]:
        with self._lock:
            pending = [j for j in self.jobs.values() if j["state"] not in FINAL_STATES]
            return [j["job_id"] for j in sorted(pending, key=lambda j: j["submitted"])]


def _job_id(spec: JobSpec) -> str:
    name = "".join(c if c.isalnum() or c in "-_" else "-" for c in spec.name)[:40]
    return f"{name}-{uuid.uuid4().hex[:8]}"


class Coordinator:
    """The job service's state and handlers; `farm_for(spec)` gives a job its foot loads."""

    def __init__(self, svc: Service, book: JobBook, farm_for: Callable[[JobSpec], Farm]):
        self.svc = svc
        self.book = book
        self.farm_for = farm_for
        self.queue: queue.Queue[str] = queue.Queue()
        self.cancelled: set[str] = set()
        self.running: str | None = None
        self._closing = threading.Event()
        for job_id in book.unfinished():  # a restart: queued and interrupted jobs go again
            self.book.update(job_id, state="queued")
            self.queue.put(job_id)
        self._thread = threading.Thread(target=self._run, name="jobs", daemon=True)

    def start(self) -> None:
        keys = self.svc.keys
        self.svc.serve(keys.jobs_submit, self.submit)
        # one queryable per request kind for every job id (Keys.job checks a concrete id)
        every = f"{keys.prefix}/jobs/*/"
        self.svc.serve(every + "status", self.status, concurrency=4)
        self.svc.serve(every + "result", self.result, concurrency=4)
        self.svc.serve(every + "cancel", self.cancel)
        self.svc.serve_status(self.report)
        self._thread.start()

    def close(self, timeout: float = 5.0) -> None:
        """Stop taking jobs; a running job stops after its simulation batch and stays in the
        book as queued, so the next coordinator resumes it from its checkpoint."""
        self._closing.set()
        self.queue.put("")  # wakes the runner
        self._thread.join(timeout)

    def report(self) -> dict[str, Any]:
        states = [j["state"] for j in self.book.jobs.values()]
        return {"queued": states.count("queued"), "running": self.running or "",
                "jobs": len(states)}  # fmt: skip

    # --- handlers ------------------------------------------------------------------------------

    def submit(self, body: dict[str, Any], ctx: Context) -> dict[str, Any]:
        text, output = body.get("job"), body.get("output")
        if not isinstance(text, str):
            raise SchemaError("submit needs 'job': the job file's TOML text")
        if not isinstance(output, str) or not Path(output).is_absolute():
            raise SchemaError("submit needs 'output': an absolute results folder path")
        spec = parse_job(text)  # JobFileError names the field
        for other in self.book.jobs.values():  # one results folder, one job
            if other["output"] == output and other["state"] not in FINAL_STATES:
                if parse_job(other["job"]) != spec:
                    raise JobFileError("output", f"{output} is in use by job {other['job_id']}")
                return {"job_id": other["job_id"], "output": output, "queued": 0}
        job_id = _job_id(spec)
        ahead = self.queue.qsize() + (self.running is not None)
        record = {"job_id": job_id, "state": "queued", "output": output, "job": text,
                  "submitted": time.time(), "progress": {}, "error": ""}  # fmt: skip
        self.book.add(record)
        self.queue.put(job_id)
        return {"job_id": job_id, "output": output, "queued": ahead}

    def _id(self, ctx: Context) -> str:
        # key: fefarm/<ns>/jobs/<id>/<sub>
        return ctx.key.split("/")[-2]

    def status(self, body: dict[str, Any], ctx: Context) -> dict[str, Any]:
        r = self.book.get(self._id(ctx))
        return {k: r[k] for k in ("job_id", "state", "output", "progress", "error")}

    def result(self, body: dict[str, Any], ctx: Context) -> dict[str, Any]:
        r = self.book.get(self._id(ctx))
        if r["state"] != "done":
            raise JobNotFinished(f"job {r['job_id']} is {r['state']}" +
                                 (f": {r['error']}" if r["error"] else ""))  # fmt: skip
        return read_json(Path(r["output"]) / "result.json")

    def cancel(self, body: dict[str, Any], ctx: Context) -> dict[str, Any]:
        r = self.book.get(self._id(ctx))
        if r["state"] == "queued":
            r = self.book.update(r["job_id"], state="cancelled")
        elif r["state"] == "running":
            self.cancelled.add(r["job_id"])
        return {"job_id": r["job_id"], "state": r["state"]}

    # --- the queue -----------------------------------------------------------------------------

    def publish(self, job_id: str, update: dict[str, Any]) -> None:
        record = self.book.update(job_id, persist=False, progress=update)
        body = {"job_id": job_id, "state": record["state"], **update}
        self.svc.session.put(self.svc.keys.job(job_id, "progress"), pack(body), encoding=ENCODING)

    def _run(self) -> None:
        while not self._closing.is_set():
            job_id = self.queue.get()
            if not job_id or self.book.get(job_id)["state"] != "queued":
                continue  # cancelled while it waited
            self.running = job_id
            self.book.update(job_id, state="running")
            self.publish(job_id, {"phase": "starting"})
            try:
                record = self.book.get(job_id)
                spec = parse_job(record["job"])
                run_job(
                    spec,
                    self.farm_for(spec),
                    Path(record["output"]),
                    progress=lambda u, j=job_id: self.publish(j, u),
                    cancelled=lambda j=job_id: j in self.cancelled or self._closing.is_set(),
                )
                state, error = "done", ""
            except JobCancelled:
                if self._closing.is_set() and job_id not in self.cancelled:
                    self.book.update(job_id, state="queued")  # resumed by the next coordinator
                    return
                state, error = "cancelled", ""
            except Exception as exc:  # the service keeps serving; the job records why
                traceback.print_exc()
                state, error = "failed", f"{type(exc).__name__}: {exc}"
            self.book.update(job_id, state=state, error=error)
            self.publish(job_id, {"phase": state, "error": error})
            self.running = None


class ClientFarm:
    """The surrogate service as a job's Farm (coordinator.job): loads through the client (hits
    answered by its local replica, misses by the service), sources and database from the replica."""

    def __init__(
        self,
        client,
        direct: FootLoads,
        lowest_talus_height: Callable[[np.ndarray], np.ndarray],
        foot_angle_range: tuple[float, float],
    ):
        self.client = client
        self.direct = direct
        self.lowest_talus_height = lowest_talus_height
        self.foot_angle_range = foot_angle_range
        self.last_source = np.array([], dtype=str)

    def loads(
        self, y: np.ndarray, theta: np.ndarray, rates: np.ndarray | None = None
    ) -> np.ndarray:
        poses = np.column_stack([np.ravel(y), np.ravel(theta)])
        values, self.last_source = self.client.predict(poses, rates)
        return values

    def database_size(self) -> int:
        return len(self.client.replica)

    def fe_usage(self) -> dict[str, int]:
        return self.client.fe_usage()

    def foot_load_seconds(self) -> dict[str, float]:
        c = self.client.counters
        return {"predict": c.predict_seconds, "service": c.service_seconds, "fe": c.fe_seconds}

    def database(self) -> tuple[np.ndarray, np.ndarray]:
        rows = np.arange(len(self.client.replica))
        return self.client.replica.poses_at(rows), self.client.replica.values_at(rows)


def surrogate_farm(session, keys: Keys, spec: JobSpec, dispatcher) -> ClientFarm:
    """A Farm on the running surrogate service, with direct FE through `dispatcher` (a
    surrogate.dispatch.Dispatcher); the job's FE mesh and surrogate settings must be the
    service's (a farm serves one FE model), else JobFileError names the field."""
    from coordinator.verify import DirectFE
    from surrogate.client import SurrogateClient
    from workers.foot import FootModel

    model = FootModel.from_level(spec.model.fe_mesh)
    client = SurrogateClient(
        session,
        keys,
        in_contact=model.in_contact,
        lookahead=spec.surrogate.lookahead,
        lookahead_spacing=spec.surrogate.lookahead_spacing,
    )
    info, s = client.info, client.info["settings"]
    want = spec.surrogate
    checks = [
        ("model.fe_mesh", spec.model.fe_mesh, info["mesh"]),
        ("surrogate.tol_force", want.tol_force, s["tolerances"][0]),
        ("surrogate.tol_moment", want.tol_moment, s["tolerances"][1]),
        ("surrogate.k_min", want.k_min, s["k_min"]),
        ("surrogate.k_max", want.k_max, s["k_max"]),
        ("surrogate.statistic", want.statistic, s["statistic"]),
        ("surrogate.preset", want.preset == "guarded", s["guard_leverage"] is not None),
    ]
    for name, job_value, farm_value in checks:
        if job_value != farm_value:
            raise JobFileError(name, f"the job asks for {job_value!r}, the farm's surrogate "
                               f"runs {farm_value!r}")  # fmt: skip
    if model.fingerprint != info["fingerprint"]:
        raise JobFileError("model.fe_mesh", f"this FE model {model.fingerprint} is not the "
                           f"farm's {info['fingerprint']}")  # fmt: skip
    return ClientFarm(
        client,
        DirectFE(dispatcher.solve, model.in_contact),
        model.lowest_talus_height,
        tuple(model.envelope["foot_angle"]),
    )


def surrogate_args(spec: JobSpec, run: Path) -> list[str]:
    """`fefarm surrogate` options for a job's own farm; its database lives in RUN."""
    s = spec.surrogate
    return ["--db", str(run / "database.sqlite"), "--mesh", spec.model.fe_mesh,
            "--preset", s.preset, "--tol-force", repr(s.tol_force),
            "--tol-moment", repr(s.tol_moment), "--statistic", s.statistic,
            "--k-min", str(s.k_min), "--k-max", str(s.k_max)]  # fmt: skip


def worker_args(spec: JobSpec) -> list[str]:
    return ["--mesh", spec.model.fe_mesh]


def cmd_coordinator(args: argparse.Namespace) -> int:
    from surrogate.dispatch import Dispatcher

    one_blas_thread()

    with Service(args, role="coordinator") as svc:
        book = JobBook(Path(args.state_dir) / f"jobs-{args.namespace}.json")
        dispatchers: dict[str, Dispatcher] = {}

        def farm_for(spec: JobSpec) -> ClientFarm:
            from workers.foot import FootModel

            fp = FootModel.from_level(spec.model.fe_mesh).fingerprint
            if fp not in dispatchers:  # direct FE jobs go to the workers of that FE model
                dispatchers[fp] = Dispatcher(svc.session, svc.keys, fp)
            return surrogate_farm(svc.session, svc.keys, spec, dispatchers[fp])

        coordinator = Coordinator(svc, book, farm_for)
        coordinator.start()
        svc.ready(extra={"jobs": len(book.jobs), "resumed": coordinator.queue.qsize()})
        try:
            svc.wait()
        finally:
            coordinator.close()
            for d in dispatchers.values():
                d.close()
    return 0


# --- the client side: submit and watch, and the embedded farm ---------------------------------


def _client_session(args: argparse.Namespace):
    from services.config import DEFAULT_ENDPOINT, load_security, open_session, session_config

    endpoints = args.connect or [DEFAULT_ENDPOINT]
    return open_session(
        session_config("client", connect=endpoints, security=load_security(args.security))
    )


def watch_job(session, keys: Keys, job_id: str, show: Callable[[dict[str, Any]], None]) -> dict:
    """Follow a job's progress publications (and poll its status, which also catches a
    coordinator restart) until it ends; returns its final status."""
    latest: dict[str, Any] = {}
    changed = threading.Event()

    def on_sample(sample) -> None:
        try:
            latest.update(unpack(sample.payload.to_bytes()))
        except CodecError:
            return
        changed.set()

    sub = session.declare_subscriber(keys.job(job_id, "progress"), on_sample)
    try:
        while True:
            changed.wait(5.0)
            changed.clear()
            if latest:
                show(dict(latest))
            r = call(session, keys.job(job_id, "status"), {}, timeout=10.0)
            if r.ok and r.body["state"] in FINAL_STATES:
                show({**r.body["progress"], "state": r.body["state"]})
                return r.body
    finally:
        sub.undeclare()


def submit_and_watch(args: argparse.Namespace, out=None) -> int:
    """`fefarm submit`: 0 when the job is done, 1 when it failed or was cancelled, 2 no farm."""
    import sys

    from coordinator.cli import ProgressLine, print_result

    out = out or sys.stdout
    try:
        spec = load_job(args.job)
    except JobFileError as e:
        print(f"fefarm submit: {args.job}: {e}", file=sys.stderr)
        return 1
    output = Path(args.output) if args.output else spec.output_dir
    try:
        session = _client_session(args)
    except ConnectionError as e:
        print(f"fefarm submit: {e}", file=sys.stderr)
        return 2
    keys = Keys(args.namespace)
    with session:
        body = {"job": Path(args.job).read_text(), "output": str(output.resolve())}
        r = call(session, keys.jobs_submit, body, timeout=30.0)
        if r.status in ("no_replier", "timeout"):
            print(f"fefarm submit: no coordinator answers on namespace {args.namespace!r}",
                  file=sys.stderr)  # fmt: skip
            return 2
        if not r.ok:
            print(f"fefarm submit: {r.error}: {r.message}", file=sys.stderr)
            return 1
        job_id = r.body["job_id"]
        print(f"job {job_id} -> {r.body['output']}", file=out, flush=True)
        if getattr(args, "no_wait", False):
            return 0
        line = ProgressLine(out)
        final = watch_job(session, keys, job_id, line.show)
        line.end()
        if final["state"] != "done":
            print(f"fefarm submit: job {job_id} {final['state']}"
                  + (f": {final['error']}" if final["error"] else ""), file=sys.stderr)  # fmt: skip
            return 1
        print(final["output"], file=out, flush=True)
        if args.json:
            print_result(call(session, keys.job(job_id, "result"), {}, timeout=30).unwrap(), True)
    return 0


def start_farm(sup, spec: JobSpec, run: Path, namespace: str, workers: int,
               coordinator: bool = True) -> str:  # fmt: skip
    """Router, surrogate (database in RUN), `workers` FE workers and the coordinator under the
    supervisor `sup`; returns the router endpoint."""
    from services.supervisor import ChildSpec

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
    import sys

    from services.supervisor import ChildFailed, Supervisor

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
    import sys

    one_blas_thread()  # the job's simulations run here: compute as its coordinator did

    from coordinator.jobfile import job_from_dict
    from coordinator.verify import verify_run
    from services.supervisor import ChildFailed, Supervisor
    from surrogate.dispatch import Dispatcher
    from workers.foot import FootModel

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
            model = FootModel.from_level(spec.model.fe_mesh)
            with _client_session(args) as session:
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
        import json

        print(json.dumps(out, indent=2, sort_keys=True))
    return 0
