"""The deployment files, checked without a Docker engine: compose wiring, Dockerfile rules,
the TLS variant's router config, and that CI runs exactly the README's test command."""

import json
import re
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml

from services.cli import build_parser
from services.commands import SERVICE_ROLES
from services.config import access_control

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"


def load(name):
    """A router config (JSON5 written as plain JSON)."""
    return json.loads((DOCKER / name).read_text())


def load_compose(name):
    return yaml.safe_load((DOCKER / name).read_text())


@pytest.fixture(scope="module")
def compose():
    return load_compose("compose.yaml")


@pytest.fixture(scope="module")
def registered():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices


def test_router_image_matches_the_python_zenoh_version(compose):
    assert compose["services"]["router"]["image"] == f"eclipse/zenoh:{version('eclipse-zenoh')}"


def test_every_fefarm_service_connects_to_the_router_it_waits_for(compose):
    router_cfg = load("zenoh/router.json5")
    port = router_cfg["listen"]["endpoints"][0].rsplit(":", 1)[1]
    assert router_cfg["scouting"]["multicast"]["enabled"] is False
    assert router_cfg["transport"]["shared_memory"]["transport_optimization"]["messages"] == ["put"]
    router = compose["services"]["router"]
    assert any(v.endswith(":/etc/zenoh/router.json5:ro") for v in router["volumes"])
    assert (DOCKER / router["volumes"][0].split(":")[0]).is_file()
    assert "--rest-http-port" in router["command"]  # the health check needs the REST plugin
    roles = {name: svc for name, svc in compose["services"].items() if name != "router"}
    assert set(roles) == set(SERVICE_ROLES)
    for name, svc in roles.items():
        cmd = svc["command"]
        assert cmd[0] == name
        assert cmd[cmd.index("--connect") + 1] == f"tcp/router:{port}"
        assert svc["depends_on"]["router"]["condition"] == "service_healthy"
        assert svc["image"] == f"fefarm:{version('fefarm')}"
        assert svc["build"] == {"context": "..", "dockerfile": "docker/Dockerfile"}
        assert "--require" in " ".join(svc["healthcheck"]["test"])
        assert name in " ".join(svc["healthcheck"]["test"])
        assert svc["restart"] == "unless-stopped"


def test_surrogate_keeps_its_database_in_a_named_volume(compose):
    sur = compose["services"]["surrogate"]
    db = sur["command"][sur["command"].index("--db") + 1]
    volume, mount = sur["volumes"][0].split(":")
    assert volume in compose["volumes"] and db.startswith(mount + "/")


def test_workers_can_be_scaled(compose):
    worker = compose["services"]["worker"]
    assert "container_name" not in worker and "ports" not in worker  # --scale worker=8
    assert "volumes" not in worker  # stateless


def test_compose_commands_parse_with_the_cli_once_their_role_exists(compose, registered):
    for name, svc in compose["services"].items():
        if name != "router" and name in registered:
            build_parser().parse_args(svc["command"])  # SystemExit on an unknown flag


def test_tls_variant_uses_tls_everywhere_and_the_project_acl():
    tls = load_compose("compose.tls.yaml")
    router = load("zenoh/router-tls.json5")
    assert router["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    roles = {}
    for subj in router["access_control"]["subjects"]:
        if "cert_common_names" in subj:
            roles[subj["id"].split("-")[0]] = subj["cert_common_names"]
    assert router["access_control"] == access_control(roles)  # scripts/docker-router-config
    assert sorted(n for names in roles.values() for n in names) == [
        "client",
        "coordinator",
        "surrogate",
        "worker",
    ]
    for name, svc in tls["services"].items():
        if name == "router":
            continue
        assert svc["command"][svc["command"].index("--connect") + 1] == "tls/router:7447"
        sec_file = next(v.split(":")[0] for v in svc["volumes"] if v.endswith("security.toml:ro"))
        sec = tomllib.loads((DOCKER / sec_file).read_text())
        assert sec["tls"]["mtls"] is True and sec["tls"]["certificate"].endswith(f"/{name}.pem")
        assert svc["environment"]["FEFARM_SECURITY"] == "/etc/fefarm/security.toml"
        assert "tls/router:7447" in " ".join(svc["healthcheck"]["test"])


def dockerfile():
    lines, buf = [], ""
    for raw in (DOCKER / "Dockerfile").read_text().splitlines():
        if raw.lstrip().startswith("#") or not raw.strip():
            continue
        buf += raw.rstrip("\\").strip() + " "
        if not raw.endswith("\\"):
            lines.append(buf.strip())
            buf = ""
    return [(ln.split(" ", 1)[0].upper(), ln.split(" ", 1)[1]) for ln in lines]


def test_dockerfile_is_multi_stage_pinned_and_runs_as_non_root():
    ins = dockerfile()
    froms = [arg for op, arg in ins if op == "FROM"]
    assert len(froms) >= 2 and " AS build" in froms[0]
    base = next(arg for op, arg in ins if op == "ARG" and arg.startswith("PYTHON_IMAGE="))
    assert re.fullmatch(r"PYTHON_IMAGE=python:3\.11\.\d+-slim-\w+", base)  # a pinned tag
    final = ins[max(i for i, (op, _) in enumerate(ins) if op == "FROM") :]
    users = [arg for op, arg in final if op == "USER"]
    assert users and not users[-1].startswith(("root", "0"))
    assert ("ENTRYPOINT", '["fefarm"]') in final
    assert not any(op == "ADD" for op, _ in ins)  # COPY only, no remote downloads
    for op, arg in ins:
        if op == "COPY" and "--from" not in arg:
            for src in arg.split()[:-1]:
                assert (ROOT / src).exists(), f"COPY source {src} missing"
    assert any("pip install --requirement" in arg for op, arg in ins if op == "RUN")


def test_image_requirements_are_exact_pins_consistent_with_the_venv():
    pins = {}
    for line in (DOCKER / "requirements.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, _, ver = line.partition("==")
            assert re.fullmatch(r"[A-Za-z0-9_.\-]+", name) and ver, f"not an exact pin: {line}"
            pins[name] = ver
    runtime = "numpy scipy scikit-fem eclipse-zenoh msgpack matplotlib numba llvmlite qdldl"
    for dep in runtime.split():
        assert pins[dep] == version(dep), f"{dep}: image pins {pins[dep]}, tested {version(dep)}"


def test_ci_runs_exactly_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = [ln.strip() for ln in (ROOT / ".ci/run").read_text().splitlines()]
    command = "scripts/with-venv python -m pytest -q"
    assert command in readme and command in ci
    assert "set -euo pipefail" in ci  # a failing (or empty: exit 5) pytest fails CI


def test_dockerignore_sends_every_copied_path_and_not_the_venv():
    rules = (ROOT / ".dockerignore").read_text().split()
    assert "**" in rules  # everything excluded unless named below
    for op, arg in dockerfile():
        if op == "COPY" and "--from" not in arg:
            for src in arg.split()[:-1]:
                assert f"!{src}" in rules or f"!{src}/" in rules, f"{src} not sent to the build"
    assert "!.venv" not in rules


@pytest.mark.integration
def test_tls_router_config_opens_and_enforces_mtls(tmp_path):
    """docker/zenoh/router-tls.json5 with real certificates, opened by zenoh 1.10.2 itself."""
    import shutil
    import subprocess

    import zenoh

    from services.config import load_security, open_session, session_config

    if shutil.which("openssl") is None:
        pytest.skip("needs openssl")
    certs = tmp_path / "certs"
    subprocess.run(
        [str(ROOT / "scripts/make-certs"), str(certs), "--", "worker"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    text = (DOCKER / "zenoh/router-tls.json5").read_text().replace("/etc/zenoh/certs", str(certs))
    cfg = json.loads(text)
    cfg["listen"]["endpoints"] = ["tls/127.0.0.1:0"]
    (tmp_path / "router.json5").write_text(json.dumps(cfg))
    router = zenoh.open(zenoh.Config.from_file(str(tmp_path / "router.json5")))
    try:
        replies = list(router.get(f"@/{router.zid()}/router", timeout=2))
        port = json.loads(replies[0].ok.payload.to_bytes())["locators"][0].rsplit(":", 1)[1]
        endpoint = [f"tls/localhost:{port}"]
        worker = (
            (DOCKER / "security/worker.toml").read_text().replace("/etc/fefarm/certs", str(certs))
        )
        (tmp_path / "worker.toml").write_text(worker)
        sec = load_security(tmp_path / "worker.toml")
        with open_session(session_config("client", connect=endpoint, security=sec)) as s:
            assert s.info.routers_zid() == [router.zid()]
        (tmp_path / "anon.toml").write_text(f'[tls]\nca = "{certs}/ca.pem"\n')
        with pytest.raises(ConnectionError):
            open_session(
                session_config(
                    "client", connect=endpoint, security=load_security(tmp_path / "anon.toml")
                )
            )
    finally:
        router.close()
