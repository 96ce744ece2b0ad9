"""The render farm over TLS (issue 14, item 4): a `dask scheduler` and a worker as processes on
127.0.0.1 with a self-signed certificate made here, driven by `--security FILE`; cluster files'
`security` key."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from assemblage.errors import RenderError

VENV_BIN = Path(sys.executable).parent
pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None or not (VENV_BIN / "dask").exists(),
    reason="needs the openssl command and Dask's `dask` command",
)


def make_certificate(folder: Path) -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 (its own CA) and its key, in PEM files."""
    cert, key = folder / "farm-cert.pem", folder / "farm-key.pem"
    subprocess.run(
        [
            "openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
            "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
            "-addext", "basicConstraints=critical,CA:TRUE",
            "-keyout", str(key), "-out", str(cert),
        ],
        check=True,
        capture_output=True,
    )  # fmt: skip
    return cert, key


@pytest.fixture(scope="module")
def tls_farm(tmp_path_factory):
    """(scheduler address tls://127.0.0.1:port, the security file, the folder)."""
    import psutil

    root = tmp_path_factory.mktemp("tls-farm")
    cert, key = make_certificate(root)
    security = root / "security.toml"
    security.write_text(f'ca = "{cert.name}"\ncert = "{cert.name}"\nkey = "{key.name}"\n')
    tls = ["--tls-ca-file", str(cert), "--tls-cert", str(cert), "--tls-key", str(key)]
    loopback = ["--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
    info = root / "scheduler.json"
    started, logs = [], []

    def start(*args, name):
        log = open(root / f"{name}.log", "wb")
        logs.append(log)
        proc = subprocess.Popen(
            [str(VENV_BIN / "dask"), *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=root,
        )
        started.append(proc)
        return proc

    try:
        start(
            "scheduler", "--protocol", "tls", *loopback, "--port", "0", *tls,
            "--scheduler-file", str(info), name="scheduler",
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while not (info.exists() and info.stat().st_size) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert info.exists(), (root / "scheduler.log").read_text()
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tls://127.0.0.1:")
        start(
            "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-nanny", *loopback,
            *tls, "--local-directory", str(root / "worker"), "--death-timeout", "60",
            name="worker",
        )  # fmt: skip
        from distributed import Client

        from assemblage.render.farm.cluster import read_security

        with Client(address, security=read_security(security), timeout=30) as client:
            client.wait_for_workers(1, timeout=90)
        yield address, security, root
    finally:
        for proc in started:
            for p in (
                psutil.Process(proc.pid).children(recursive=True) if proc.poll() is None else []
            ):
                p.kill()
            proc.kill()
            proc.wait(timeout=30)
        for log in logs:
            log.close()


def test_render_on_a_tls_farm_with_security_file(tls_farm, tmp_path):
    from PIL import Image
    from typer.testing import CliRunner

    from assemblage import Genome
    from assemblage.cli import app

    address, security, _ = tls_farm
    g = Genome.from_texts({"type": "x", "rotation": "y", "size": "0.5", "x": "x", "y": "y"})
    g.save(tmp_path / "g.json")
    common = ["render", tmp_path / "g.json", "--n", 8, "--width", 64, "--height", 64]
    common += ["--renderer", "povray", "--quality", "draft"]
    runner = CliRunner()
    r = runner.invoke(
        app,
        [str(a) for a in [*common, "--slices", 2, "--scheduler", address, "--security", security,
                          "--out", tmp_path / "tls.png"]],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, [str(a) for a in [*common, "--out", tmp_path / "one.png"]])
    assert r.exit_code == 0, r.output
    with Image.open(tmp_path / "tls.png") as a, Image.open(tmp_path / "one.png") as b:
        assert a.tobytes() == b.tobytes()  # merged TLS slices are the single run, bit for bit


def test_a_tls_scheduler_without_security_is_one_clear_line(tls_farm):
    from assemblage.render.farm import BackendSpec

    address, security, _ = tls_farm
    with pytest.raises(RenderError, match="tls:// farm needs its certificates .*--security"):
        BackendSpec(address).open()
    with pytest.raises(RenderError, match="--security is for tls:// schedulers"):
        BackendSpec("tcp://127.0.0.1:1", security=security).open()


def test_security_files_are_checked_key_by_key(tmp_path):
    from assemblage.render.farm.cluster import read_security

    cert, key = make_certificate(tmp_path)
    (tmp_path / "notes.txt").write_text("not a certificate")
    cases = {
        'ca = "farm-cert.pem"\n': "security needs 'cert'",
        f'ca = "{cert.name}"\ncert = "missing.pem"\n': "cert = 'missing.pem': no such file",
        f'ca = "notes.txt"\ncert = "{cert.name}"\n': "ca = 'notes.txt' is not a PEM file",
        f'ca = "{cert.name}"\ncert = "{cert.name}"\npassword = "x"\n': "unknown security setting",
        "ca = ": "not valid TOML",
    }
    for text, message in cases.items():
        path = tmp_path / "s.toml"
        path.write_text(text)
        with pytest.raises(RenderError, match=message):
            read_security(path)
    path.write_text(f'ca = "{cert.name}"\ncert = "{cert.name}"\nkey = "{key.name}"\n')
    sec = read_security(path)
    assert sec.require_encryption and sec.tls_client_cert == str(tmp_path / cert.name)


def test_a_cluster_file_can_make_a_jobqueue_cluster_speak_tls(tmp_path):
    pytest.importorskip("dask_jobqueue")
    from assemblage.render.farm.cluster import jobqueue_cluster, read_cluster_config

    cert, key = make_certificate(tmp_path)
    (tmp_path / "security.toml").write_text(
        f'ca = "{cert.name}"\ncert = "{cert.name}"\nkey = "{key.name}"\n'
    )
    for security in (
        'security = "security.toml"\n',
        f'[security]\nca = "{cert.name}"\ncert = "{cert.name}"\nkey = "{key.name}"\n',
    ):
        path = tmp_path / "condor.toml"
        path.write_text(f'cores = 1\nmemory = "1GB"\ndisk = "1GB"\n{security}')
        settings = read_cluster_config("htcondor", path)
        cluster = jobqueue_cluster("htcondor", settings)
        try:
            assert cluster.scheduler_address.startswith("tls://")
            assert "--tls-ca-file" in cluster.job_script()
        finally:
            cluster.close()
    path.write_text('cores = 1\nmemory = "1GB"\ndisk = "1GB"\n[security]\nca = "nope.pem"\n')
    with pytest.raises(RenderError, match="condor.toml: security: security needs 'cert'"):
        read_cluster_config("htcondor", path)
