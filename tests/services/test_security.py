"""Security against a real router: TLS, mutual TLS, user/password and the role ACL.

Certificates come from scripts/make-certs (openssl), as a user would make them.
"""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import start_router
from fabric_helpers import EchoProcess, read_lines_until, wait_until

from services.config import load_security, open_session, session_config
from services.keys import Keys
from services.liveliness import alive
from services.rpc import NO_REPLIER, call, gather, serve, wait_for_server

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command"),
]
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    subprocess.run(
        [str(ROOT / "scripts/make-certs"), str(d), "--", "worker-1", "alice"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return d


def security_file(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def client(endpoint, sec_path=None):
    sec = load_security(sec_path) if sec_path else None
    return open_session(session_config("client", connect=[endpoint], security=sec))


def tls_endpoint(router):
    port = router.endpoint.rsplit(":", 1)[1]
    return f"tls/localhost:{port}"  # the name the router certificate carries


def router_status(session):
    return [r.body for r in gather(session, Keys().status_glob, timeout=3) if r.ok]


def test_tls_router_serves_clients_that_trust_its_ca_and_refuses_others(certs, tmp_path):
    rsec = security_file(
        tmp_path / "router.toml",
        f"""
[tls]
ca = "{certs}/ca.pem"
certificate = "{certs}/router.pem"
private_key = "{certs}/router.key"
""",
    )
    csec = security_file(tmp_path / "client.toml", f'[tls]\nca = "{certs}/ca.pem"\n')
    router = start_router("tls/127.0.0.1:0", "--security", str(rsec))
    try:
        assert router.endpoint.startswith("tls/")
        with client(tls_endpoint(router), csec) as s:
            (status,) = router_status(s)
            assert status["role"] == "router" and status["id"] == router.info["id"]
        with pytest.raises(ConnectionError):  # no CA: the router's certificate is not trusted
            client(tls_endpoint(router))
        with pytest.raises(ConnectionError):  # plain TCP to a TLS port
            client("tcp/" + tls_endpoint(router).split("/", 1)[1])
    finally:
        router.stop()


def test_mutual_tls_refuses_a_client_without_a_certificate(certs, tmp_path):
    rsec = security_file(
        tmp_path / "router.toml",
        f"""
[tls]
ca = "{certs}/ca.pem"
certificate = "{certs}/router.pem"
private_key = "{certs}/router.key"
mtls = true
""",
    )
    alice = security_file(
        tmp_path / "alice.toml",
        f"""
[tls]
ca = "{certs}/ca.pem"
certificate = "{certs}/alice.pem"
private_key = "{certs}/alice.key"
mtls = true
""",
    )
    anonymous = security_file(tmp_path / "anon.toml", f'[tls]\nca = "{certs}/ca.pem"\n')
    router = start_router("tls/127.0.0.1:0", "--security", str(rsec))
    try:
        with client(tls_endpoint(router), alice) as s:
            assert len(router_status(s)) == 1
        with pytest.raises(ConnectionError):
            client(tls_endpoint(router), anonymous)
    finally:
        router.stop()


@pytest.fixture
def acl_farm(tmp_path):
    """A router with user/password auth and roles; returns (router, {user: security file})."""
    users = {"svc": "s3cret-s", "worker-1": "s3cret-w", "alice": "s3cret-a"}
    (tmp_path / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
    rsec = security_file(
        tmp_path / "router.toml",
        """
[router]
users_file = "users.txt"
[router.roles]
service = ["svc"]
worker = ["worker-1"]
client = ["alice"]
""",
    )
    files = {
        u: security_file(tmp_path / f"{u}.toml", f'user = "{u}"\npassword = "{p}"\n')
        for u, p in users.items()
    }
    files["intruder"] = security_file(
        tmp_path / "intruder.toml", 'user = "alice"\npassword = "guess"\n'
    )
    router = start_router("tcp/127.0.0.1:0", "--security", str(rsec))
    yield router, files
    router.stop()


def test_wrong_password_is_refused(acl_farm):
    router, files = acl_farm
    with pytest.raises(ConnectionError):
        client(router.endpoint, files["intruder"])
    with pytest.raises(ConnectionError):
        client(router.endpoint)  # no credentials at all


def test_acl_lets_each_role_do_only_its_part(acl_farm, namespace):
    router, files = acl_farm
    keys = Keys(namespace)
    worker = EchoProcess(
        router.endpoint, namespace, "worker-1", "--security", str(files["worker-1"])
    )
    svc, alice, wsess = (client(router.endpoint, files[u]) for u in ("svc", "alice", "worker-1"))
    surrogate = serve(svc, keys.surrogate_query, lambda body, ctx: {"values": [1.0]})
    try:
        assert wait_for_server(svc, keys.surrogate_query, timeout=5)
        solve = keys.worker_solve("worker-1")
        # the worker's token and queryable got through: the service dispatches an FE job to it
        assert wait_until(
            lambda: alive(svc, keys.workers_glob) == [keys.worker_token("worker-1")], 5
        )
        assert call(svc, solve, {"pose": [0.05, 0.0]}, timeout=5).body == {
            "echo": {"pose": [0.05, 0.0]}
        }
        # a client may query the surrogate, but may not use a worker directly
        assert call(alice, keys.surrogate_query, {}, timeout=5).body == {"values": [1.0]}
        assert call(alice, solve, {"pose": [0.05, 0.0]}, timeout=2).status == NO_REPLIER
        # a client may read the farm's status (what `fefarm status` does)
        answers = gather(alice, keys.status_glob, timeout=3)
        assert [(a.body["role"], a.body["id"]) for a in answers] == [("worker", "worker-1")]
        # the worker container's health check runs with the worker's identity
        check = subprocess.run(
            [
                sys.executable,
                "-m",
                "services.cli",
                "status",
                "--connect",
                router.endpoint,
                "--namespace",
                namespace,
                "--security",
                str(files["worker-1"]),
                "--require",
                "worker",
                "--host",
                socket.gethostname(),
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert check.returncode == 0, check.stderr
        assert "1 healthy worker on host" in check.stdout
        # a worker may only serve: its own queries go nowhere
        assert call(wsess, keys.surrogate_query, {}, timeout=2).status == NO_REPLIER
        # a worker may not pose as the surrogate
        fake = serve(wsess, keys.jobs_submit, lambda b, c: {"job": "fake"})
        try:
            assert not wait_for_server(svc, keys.jobs_submit, timeout=1)  # never declared
            assert call(alice, keys.jobs_submit, {}, timeout=2).status == NO_REPLIER
        finally:
            fake.close()
    finally:
        surrogate.close()
        for s in (svc, alice, wsess):
            s.close()
        worker.close()


def test_mutual_tls_identities_get_their_roles_from_certificate_names(certs, tmp_path, namespace):
    def mtls_file(name, extra=""):
        return security_file(
            tmp_path / f"{name}.toml",
            f"""
[tls]
ca = "{certs}/ca.pem"
certificate = "{certs}/{name}.pem"
private_key = "{certs}/{name}.key"
mtls = true
{extra}""",
        )

    rsec = mtls_file("router", '[router.roles]\nworker = ["worker-1"]\nclient = ["alice"]\n')
    router = start_router("tls/127.0.0.1:0", "--security", str(rsec))
    keys = Keys(namespace)
    try:
        endpoint = tls_endpoint(router)
        worker = EchoProcess(
            endpoint, namespace, "worker-1", "--security", str(mtls_file("worker-1"))
        )
        try:
            with client(endpoint, mtls_file("alice")) as alice:
                assert wait_until(lambda: alive(alice, keys.workers_glob) != [], 5)
                answers = gather(alice, keys.status_glob, timeout=3)
                assert [a.body["id"] for a in answers] == ["worker-1"]
                denied = call(alice, keys.worker_solve("worker-1"), {}, timeout=2)
                assert denied.status == NO_REPLIER
        finally:
            worker.close()
    finally:
        router.stop()


def test_up_runs_a_whole_tls_farm_from_one_security_file(certs, tmp_path):
    from services.commands import _registered_commands

    if "worker" not in _registered_commands():
        pytest.skip("no worker role registered yet")
    farm = security_file(
        tmp_path / "farm.toml",
        f"""
[tls]
ca = "{certs}/ca.pem"
certificate = "{certs}/router.pem"
private_key = "{certs}/router.key"
""",
    )
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--listen",
            "tls/127.0.0.1:0",
            "--only",
            "worker",
            "--workers",
            "1",
            "--security",
            str(farm),
            "--grace",
            "10",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        lines = []
        ready = read_lines_until(proc.stdout, lines, lambda line: line.startswith("READY "), 120)
        assert ready, "fefarm up did not get ready in 120 s:\n" + "".join(lines)
        info = json.loads(lines[-1][6:])
        assert info["endpoint"].startswith("tls/") and set(info["children"]) == {
            "router",
            "worker-1",
        }
        with client(info["endpoint"], farm) as s:
            assert wait_until(lambda: len(alive(s, Keys().workers_glob)) == 1, 10)
        with pytest.raises(ConnectionError):
            client(info["endpoint"])  # without the CA
        proc.send_signal(signal.SIGTERM)
        # read its output while it stops: unread, a full pipe would block its last writes
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
