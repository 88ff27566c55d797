"""The supervisor and `fefarm up`: READY, a dying child reported and restarted, no orphans."""

import json
import os
import signal
import subprocess
import sys

import pytest
from conftest import Capture
from fabric_helpers import pid_gone, read_lines_until, wait_until

from services.supervisor import ChildFailed, ChildSpec, Supervisor

pytestmark = pytest.mark.integration


def router_spec(name, restart=False):
    return ChildSpec(name, ["router", "--listen", "tcp/127.0.0.1:0"], restart=restart)


def test_crashing_child_is_reported_and_restarted_only_if_its_spec_says_so():
    out = Capture()
    sup = Supervisor(out=out, grace=5)
    try:
        keep = sup.start(router_spec("keep", restart=True))
        once = sup.start(router_spec("once"))
        assert keep.info["role"] == "router" and keep.info["endpoints"][0].startswith("tcp/")
        first_pid = keep.proc.pid
        os.kill(keep.proc.pid, signal.SIGKILL)
        os.kill(once.proc.pid, signal.SIGKILL)

        def restarted():
            sup.poll()
            return "keep" in sup.children and sup.children["keep"].proc.pid != first_pid

        assert wait_until(restarted, 20)
        kinds = [(kind, name) for kind, name, _ in sup.events]
        assert ("exited", "keep") in kinds and ("restarted", "keep") in kinds
        assert ("exited", "once") in kinds and ("restarted", "once") not in kinds
        assert set(sup.children) == {"keep"}
        assert "[supervisor] once exited: code -9" in out.text
        assert sup.children["keep"].proc.poll() is None
    finally:
        sup.stop()


def test_a_child_that_dies_before_ready_raises_child_failed():
    sup = Supervisor(out=Capture(), grace=5)
    with pytest.raises(ChildFailed, match="exited with code 2 before it was ready"):
        sup.start(ChildSpec("bad", ["router", "--no-such-flag"]))
    assert sup.children == {}


def test_stop_terminates_every_child_and_leaves_no_process():
    sup = Supervisor(out=Capture(), grace=5)
    pids = [sup.start(router_spec(f"r{i}")).proc.pid for i in range(2)]
    procs = [c.proc for c in sup.children.values()]
    sup.stop()
    assert all(pid_gone(p) for p in pids)
    assert [p.returncode for p in procs] == [0, 0]  # SIGTERM: graceful exit code 0


def start_up(*extra):
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--listen",
            "tcp/127.0.0.1:0",
            "--only",
            "router",
            "--grace",
            "5",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    lines = []
    try:
        if read_lines_until(proc.stdout, lines, lambda line: line.startswith("READY "), 60):
            return proc, json.loads(lines[-1][6:]), lines
        raise AssertionError("fefarm up did not get ready in 60 s:\n" + "".join(lines))
    except BaseException:
        os.killpg(proc.pid, signal.SIGTERM)  # its children follow (parent-death signal)
        proc.wait()
        raise


def read_until(proc, lines, text, timeout=20, *, at_start=False):
    """Read `proc`'s output into `lines` until a line contains (or starts with) `text`."""

    def done(line):
        return line.startswith(text) if at_start else text in line

    return read_lines_until(proc.stdout, lines, done, timeout)


def stop_up(proc, timeout):
    """SIGTERM `fefarm up` and read its output until it exits; if it does not within `timeout` s,
    fail with its threads' stacks (SIGUSR1: faulthandler) and ps of its children."""
    proc.send_signal(signal.SIGTERM)
    try:
        # read its output while it stops: unread, a full pipe would block its last writes
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGUSR1)
        try:
            out, _ = proc.communicate(timeout=5)
        except subprocess.TimeoutExpired as e:
            out = e.output.decode(errors="replace") if isinstance(e.output, bytes) else e.output
        ps = subprocess.run(
            ["ps", "-eo", "pid,pgid,stat,etime,args"], capture_output=True, text=True, timeout=30
        )
        pytest.fail(f"fefarm up still running {timeout} s after SIGTERM:\n{out}\n{ps.stdout}")
    assert proc.returncode == 0, out
    return out


def test_up_reports_a_killed_child_restarts_it_and_sigterm_stops_all():
    proc, info, lines = start_up()
    try:
        router_pid = info["children"]["router"]
        endpoint = info["endpoint"]
        os.kill(router_pid, signal.SIGKILL)
        assert read_until(proc, lines, "[supervisor] router exited: code -9"), "".join(lines)
        assert read_until(proc, lines, "[supervisor] router restarted"), "".join(lines)
        # the restarted router came back on the same endpoint
        status = subprocess.run(
            [sys.executable, "-m", "services.cli", "status", "--json", "--connect", endpoint],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert status.returncode == 0, status.stderr
        routers = [s for s in json.loads(status.stdout)["services"] if s["role"] == "router"]
        assert len(routers) == 1 and routers[0]["pid"] != router_pid
        new_pid = routers[0]["pid"]
        stop_up(proc, 20)
        assert pid_gone(new_pid) and pid_gone(router_pid)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()


def test_sigusr1_prints_every_thread_stack_and_the_process_keeps_running():
    proc, info, lines = start_up()
    try:
        proc.send_signal(signal.SIGUSR1)
        assert read_until(proc, lines, "most recent call first"), "".join(lines)
        assert read_until(proc, lines, 'File "'), "".join(lines)
        assert proc.poll() is None
        stop_up(proc, 20)
        assert pid_gone(info["children"]["router"])
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()


def test_children_die_with_a_sigkilled_supervisor():
    proc, info, _ = start_up()
    try:
        child = info["children"]["router"]
        proc.kill()  # SIGKILL: no chance to clean up; the kernel's parent-death signal does it
        proc.wait()
        assert wait_until(lambda: pid_gone(child), 10)
    finally:
        proc.stdout.close()


def test_up_starts_every_registered_role_and_stops_them_all(tmp_path):
    from services.commands import SERVICE_ROLES, _registered_commands

    roles = [r for r in SERVICE_ROLES if r in _registered_commands()]
    expected = {"router"} | {("worker-1" if r == "worker" else r) for r in roles}
    expected |= {"worker-2"} if "worker" in roles else set()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--listen",
            "tcp/127.0.0.1:0",
            "--workers",
            "2",
            "--db",
            str(tmp_path / "farm.sqlite"),
            "--grace",
            "10",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    lines = []
    try:
        assert read_until(proc, lines, "READY ", timeout=120, at_start=True), "".join(lines)
        info = json.loads(next(ln for ln in lines if ln.startswith("READY "))[6:])
        assert set(info["children"]) == expected
        status = subprocess.run(
            [
                sys.executable,
                "-m",
                "services.cli",
                "status",
                "--json",
                "--connect",
                info["endpoint"],
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
        state = json.loads(status.stdout)
        pids = {s["pid"] for s in state["services"]}
        assert pids == set(info["children"].values())  # every child answers its status
        if "worker" in roles:
            assert len(state["workers"]) == 2
            os.kill(info["children"]["worker-1"], signal.SIGKILL)
            assert read_until(proc, lines, "[supervisor] worker-1 restarted", 120), "".join(lines)
        stop_up(proc, 60)
        assert all(pid_gone(p) for p in info["children"].values())
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()


def test_up_with_connect_adds_workers_to_an_existing_router(router, namespace):
    """What another machine runs: `fefarm up --connect HEAD --only worker --workers 2`, here
    with the coarse mesh, which every worker must then run."""
    from services.commands import _registered_commands

    if "worker" not in _registered_commands():
        pytest.skip("no worker role registered yet")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--connect",
            router.endpoint,
            "--namespace",
            namespace,
            "--only",
            "worker",
            "--workers",
            "2",
            "--mesh",
            "coarse",
            "--grace",
            "10",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    lines = []
    try:
        assert read_until(proc, lines, "READY ", timeout=120, at_start=True), "".join(lines)
        info = json.loads(lines[-1][6:])
        assert set(info["children"]) == {"worker-1", "worker-2"}  # no router of its own
        status = subprocess.run(
            [
                sys.executable,
                "-m",
                "services.cli",
                "status",
                "--json",
                "--connect",
                router.endpoint,
                "--namespace",
                namespace,
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
        state = json.loads(status.stdout)
        assert len(state["workers"]) == 2
        assert {s["pid"] for s in state["services"]} == set(info["children"].values())
        assert {s["mesh"] for s in state["services"]} == {"coarse"}
        stop_up(proc, 60)
        assert router.proc.poll() is None  # the head's router is untouched
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()


def test_parent_death_signal_is_not_inherited_by_grandchildren():
    """A supervised child's own plain subprocesses must not mistake it for a dead supervisor."""
    grandchild = (
        "from services.supervisor import die_with_parent; die_with_parent(); print('alive')"
    )
    child = (
        "import subprocess, sys; from services.supervisor import die_with_parent; "
        "die_with_parent(); "
        f"print(subprocess.run([sys.executable, '-c', {grandchild!r}], capture_output=True, "
        "text=True, timeout=60).stdout.strip())"
    )
    env = dict(os.environ, FEFARM_SUPERVISOR_PID=str(os.getpid()))
    out = subprocess.run(
        [sys.executable, "-c", child], env=env, capture_output=True, text=True, timeout=90
    )
    assert (out.returncode, out.stdout.strip()) == (0, "alive"), out.stderr
