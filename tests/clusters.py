"""Real servers for the cluster tests (tests/test_cluster.py): a local Ray cluster and a PostgreSQL server.

Both are started once per module that uses them (only tests/test_cluster.py) on loopback (free ports,
temporary directories) and torn down when it ends, so nothing of them runs beside the rest of the suite:
``ray start --head`` in its own process group (stopped by signalling that group, so no other Ray on the
machine is touched) and ``initdb`` + ``pg_ctl`` on a temporary data directory (run as user ``postgres`` when
the tests run as root, as PostgreSQL refuses root). A test is skipped only where the platform cannot
provide one, with a message naming what is missing.
"""

from __future__ import annotations

import glob
import importlib.util
import os
import pwd
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stop_group(pgid: int, grace: float = 3.0) -> None:
    """SIGTERM the process group ``pgid`` (started by these fixtures), then SIGKILL what is left."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if not _group_alive(pgid):
            return
        os.killpg(pgid, sig)
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and _group_alive(pgid):
            time.sleep(0.1)


# ------------------------------------------------------------------------------------------------ Ray
class RayCluster:
    """A head node on loopback with 2 CPUs and 1 declared GPU (a resource Ray schedules by, no device: the
    ``--gpus-per-run`` test): ``address`` for ``--ray-address``; its processes form group ``pgid``."""

    def __init__(self, address: str, pgid: int, temp: str):
        self.address, self.pgid, self.temp = address, pgid, temp


@pytest.fixture(scope="module")
def ray_cluster():
    if importlib.util.find_spec("ray") is None:
        pytest.skip("Ray is not installed (pip install 'overbench[ray]'; `make test` installs it)")
    ray_bin = Path(sys.executable).parent / "ray"
    if not ray_bin.exists():
        pytest.skip(f"no `ray` command beside {sys.executable}")
    temp = tempfile.mkdtemp(prefix="obray-")  # short: Ray's socket paths must fit in 107 bytes
    token = Path(temp) / "auth_token"  # Ray >= 2.5x authenticates clients with a token
    token.write_text(secrets.token_hex(32))
    saved = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)  # the bench subprocesses inherit it
    port = free_port()
    started = time.monotonic()
    proc = subprocess.Popen([str(ray_bin), "start", "--head", "--port", str(port), "--node-ip-address", "127.0.0.1",
                             "--num-cpus", "2", "--num-gpus", "1", "--include-dashboard=false", "--disable-usage-stats",
                             "--temp-dir", str(Path(temp) / "t")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    out, _ = proc.communicate(timeout=120)
    try:
        if proc.returncode != 0:
            pytest.fail(f"`ray start --head` failed ({proc.returncode}):\n{out[-3000:]}")
        print(f"\n[ray cluster up in {time.monotonic() - started:.1f} s at 127.0.0.1:{port}]", file=sys.stderr)
        yield RayCluster(f"127.0.0.1:{port}", proc.pid, temp)
    finally:
        stop_group(proc.pid)
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        else:
            os.environ["RAY_AUTH_TOKEN_PATH"] = saved
        shutil.rmtree(temp, ignore_errors=True)


@pytest.fixture(scope="module")
def ray_here(ray_cluster):
    """This test process joined to :func:`ray_cluster` as a driver, for the whole module: the tests that call
    :class:`RayExecutor` or ``bench.cli.main`` in-process share one Ray job, so its worker processes (torch
    imported) are started once, not once per test."""
    import ray

    ray.init(address=ray_cluster.address, log_to_driver=False)
    try:
        yield ray_cluster
    finally:
        ray.shutdown()


# ------------------------------------------------------------------------------------------------ PostgreSQL
def _pg_binary(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


class PostgresServer:
    """A running server; :meth:`new_database` gives each test its own database URL."""

    def __init__(self, port: int):
        self.port = port

    def url(self, database: str = "postgres", driver: str = "postgresql+psycopg") -> str:
        return f"{driver}://bench@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        import psycopg

        name = f"t_{uuid.uuid4().hex[:10]}"
        with psycopg.connect(f"host=127.0.0.1 port={self.port} user=bench dbname=postgres", autocommit=True) as c:
            c.execute(f"CREATE DATABASE {name}")
        return self.url(name)


@pytest.fixture(scope="module")
def postgres():
    initdb, pg_ctl = _pg_binary("initdb"), _pg_binary("pg_ctl")
    if not (initdb and pg_ctl):
        pytest.skip("PostgreSQL server binaries (initdb, pg_ctl) not found (Debian: apt-get install postgresql)")
    if importlib.util.find_spec("psycopg") is None:
        pytest.skip("the psycopg driver is not installed (pip install 'psycopg[binary]'; `make test` installs it)")
    base = tempfile.mkdtemp(prefix="obpg-")
    as_user: list[str] = []
    if os.geteuid() == 0:  # PostgreSQL will not run as root
        try:
            user = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no `postgres` user to run the server as")
        os.chown(base, user.pw_uid, user.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    data, log = os.path.join(base, "data"), os.path.join(base, "server.log")
    port = free_port()
    started = time.monotonic()

    def run(*cmd: str) -> None:
        r = subprocess.run([*as_user, *cmd], capture_output=True, text=True, timeout=120, check=False)
        if r.returncode != 0:
            text = Path(log).read_text()[-2000:] if os.path.exists(log) else ""
            pytest.fail(f"{' '.join(cmd[:2])} failed ({r.returncode}): {r.stdout[-1500:]}{r.stderr[-1500:]}\n{text}")

    try:
        run(initdb, "-D", data, "-A", "trust", "-U", "bench", "-E", "UTF8", "--no-sync")
        options = f"-p {port} -k {base} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=200"
        run(pg_ctl, "-D", data, "-l", log, "-w", "-t", "60", "-o", options, "start")
        print(f"\n[postgres up in {time.monotonic() - started:.1f} s at 127.0.0.1:{port}]", file=sys.stderr)
        yield PostgresServer(port)
    finally:
        if os.path.exists(os.path.join(data, "postmaster.pid")):
            subprocess.run([*as_user, pg_ctl, "-D", data, "-m", "immediate", "-w", "stop"], capture_output=True,
                           timeout=60, check=False)
        shutil.rmtree(base, ignore_errors=True)
