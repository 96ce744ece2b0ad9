"""A single-node SLURM cluster in a folder: munged, slurmctld, slurmd and a generated slurm.conf.

`LocalSlurm(root).start()` writes a munge key and a `slurm.conf` whose state, spool, log and pid
paths all lie under `root`, starts `munged` (its own key and socket), `slurmctld` and `slurmd` in
the foreground as child processes on free loopback ports, and waits until the node is idle;
`stop()` ends exactly those three processes, by their pid. The client commands (`sbatch`,
`squeue`, `scancel`, and dask-jobqueue's calls of them) find this cluster through `SLURM_CONF`
(`environ()`). Jobs run as the submitting user (root) with its environment, so a job's Python is
this process's, with the same `PYTHONPATH`.

`unavailable()` says why it cannot run here (not Linux, not root, a daemon not installed), or
None. Used by the SLURM tests (`tests/render/test_slurm.py`) and `benchmarks/bench_farm.py`.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

#: Daemons and client commands the cluster needs (Debian: slurm-wlm, munge).
PROGRAMS = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo", "scontrol")
#: The one node's name, and its partition.
NODE = "assemblage-node"
PARTITION = "render"


def unavailable() -> str | None:
    """Why a single-node SLURM cluster cannot be brought up here, or None when it can."""
    if not sys.platform.startswith("linux"):
        return "a local SLURM cluster needs Linux"
    if os.geteuid() != 0:
        return "a local SLURM cluster needs root (slurmd starts jobs as their user)"
    missing = [p for p in PROGRAMS if _which(p) is None]
    if missing:
        return (
            f"SLURM is not installed ({', '.join(missing)} missing): "
            "apt-get install slurm-wlm munge (scripts/system-packages.txt)"
        )
    return None


def _which(name: str) -> str | None:
    return shutil.which(name) or shutil.which(name, path="/usr/sbin:/sbin:/usr/bin")


def _free_ports(count: int) -> list[int]:
    held, ports = [], []
    for _ in range(count):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        held.append(s)
        ports.append(s.getsockname()[1])
    for s in held:
        s.close()
    return ports


class LocalSlurm:
    """A single-node SLURM cluster whose every file lies under `root`.

    Parameters
    ----------
    root : an empty folder (state, spool, logs, pid files, the munge key and socket).
    cpus : CPUs the node offers (more than the machine has is fine: jobs share the cores).
    memory_mb : the node's memory in MB (jobs asking for more are refused).
    """

    def __init__(self, root: str | os.PathLike, *, cpus: int = 4, memory_mb: int = 8000):
        self.root = Path(root)
        self.cpus = int(cpus)
        self.memory_mb = int(memory_mb)
        self.name = f"asm{uuid.uuid4().hex[:8]}"  # the cluster's name (jobs see SLURM_CLUSTER_NAME)
        self.conf = self.root / "slurm.conf"
        self.socket = self.root / "munge" / "munge.socket"
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: list = []

    def __repr__(self) -> str:
        return f"LocalSlurm({str(self.root)!r}, running={sorted(self.procs)})"

    # -- configuration ------------------------------------------------------------------------
    def environ(self) -> dict[str, str]:
        """Environment variables that point SLURM's client commands at this cluster."""
        return {"SLURM_CONF": str(self.conf)}

    def _write_config(self) -> None:
        for d in ("munge", "state", "spool", "log", "run", "jobs"):
            (self.root / d).mkdir(parents=True, exist_ok=True)
        os.chmod(self.root / "munge", 0o700)
        key = self.root / "munge" / "munge.key"
        key.write_bytes(os.urandom(1024))
        os.chmod(key, 0o600)
        ctld_port, slurmd_port = _free_ports(2)
        host = socket.gethostname().split(".")[0]
        r = self.root
        lines = {
            "ClusterName": self.name,
            "SlurmctldHost": f"{host}(127.0.0.1)",
            "SlurmctldPort": ctld_port,
            "SlurmdPort": slurmd_port,
            "SlurmUser": "root",
            "SlurmdUser": "root",
            "AuthType": "auth/munge",
            "CredType": "cred/munge",
            "AuthInfo": f"socket={self.socket}",
            "StateSaveLocation": r / "state",
            "SlurmdSpoolDir": r / "spool",
            "SlurmctldPidFile": r / "run" / "slurmctld.pid",
            "SlurmdPidFile": r / "run" / "slurmd.pid",
            "SlurmctldLogFile": r / "log" / "slurmctld.log",
            "SlurmdLogFile": r / "log" / "slurmd.log",
            "SlurmctldDebug": "info",
            "SlurmdDebug": "info",
            "ProctrackType": "proctrack/linuxproc",  # no cgroups needed
            "TaskPlugin": "task/none",
            "JobAcctGatherType": "jobacct_gather/none",
            "AccountingStorageType": "accounting_storage/none",
            "JobCompType": "jobcomp/none",
            "MpiDefault": "none",
            "SwitchType": "switch/none",
            "SchedulerType": "sched/builtin",
            "SchedulerParameters": "batch_sched_delay=0,sched_min_interval=0",
            "SelectType": "select/cons_tres",
            "SelectTypeParameters": "CR_Core",  # several jobs share the node, one per core
            "SlurmdParameters": "config_overrides",  # believe CPUs= below, not the hardware
            "ReturnToService": 2,
            "KillWait": 5,
            "MinJobAge": 300,
            "SlurmdTimeout": 60,
            "InactiveLimit": 0,
            "MessageTimeout": 10,
        }
        text = "".join(f"{k}={v}\n" for k, v in lines.items())
        text += (
            f"NodeName={NODE} NodeHostname={host} NodeAddr=127.0.0.1 CPUs={self.cpus} "
            f"RealMemory={self.memory_mb} State=UNKNOWN\n"
            f"PartitionName={PARTITION} Nodes={NODE} Default=YES MaxTime=INFINITE State=UP\n"
        )
        self.conf.write_text(text)

    # -- life cycle ---------------------------------------------------------------------------
    def start(self, timeout: float = 60) -> LocalSlurm:
        """Write the configuration, start the three daemons and wait until the node is idle."""
        self._write_config()
        try:
            self._start(
                "munged",
                [
                    _which("munged"),
                    "--foreground",
                    "--force",
                    f"--key-file={self.root / 'munge' / 'munge.key'}",
                    f"--socket={self.socket}",
                    f"--pid-file={self.root / 'run' / 'munged.pid'}",
                    f"--log-file={self.root / 'log' / 'munged.log'}",
                    f"--seed-file={self.root / 'munge' / 'munged.seed'}",
                    "--num-threads=2",
                ],
            )
            self._wait(lambda: self.socket.exists(), timeout, "munged did not open its socket")
            self._start("slurmctld", [_which("slurmctld"), "-D", "-i", "-f", str(self.conf)])
            self._wait(self._controller_up, timeout, "slurmctld did not answer")
            self._start("slurmd", [_which("slurmd"), "-D", "-N", NODE, "-f", str(self.conf)])
            self._wait(lambda: self.node_state() == "idle", timeout, "the node did not come up")
        except BaseException:
            self.stop()
            raise
        return self

    def _start(self, name: str, args: list) -> None:
        log = open(self.root / "log" / f"{name}.out", "wb")
        self._logs.append(log)
        env = {**os.environ, **self.environ()}
        self.procs[name] = subprocess.Popen(
            [str(a) for a in args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=self.root,
            env=env,
        )

    def _wait(self, condition, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for name, proc in self.procs.items():
                if proc.poll() is not None:
                    raise RuntimeError(
                        f"{name} exited with status {proc.returncode}:\n{self.logs()}"
                    )
            if condition():
                return
            time.sleep(0.2)
        raise RuntimeError(f"{what} within {timeout:g} s:\n{self.logs()}")

    def logs(self, lines: int = 15) -> str:
        """The last lines of every daemon's log (for failure messages)."""
        out = []
        for path in sorted((self.root / "log").glob("*")):
            tail = path.read_text(errors="replace").splitlines()[-lines:]
            out.append(f"--- {path.name}\n" + "\n".join(tail))
        return "\n".join(out)

    def stop(self, timeout: float = 15) -> None:
        """Cancel the cluster's jobs, then end the daemons this object started (slurmd,
        slurmctld, munged) by their pid; a job step left behind (a `slurmstepd` or a job's
        process, known by this cluster's `SLURM_CONF` in its environment) is killed last."""
        if self.procs.get("slurmctld") is not None and self.procs["slurmctld"].poll() is None:
            try:
                self.command("scancel", "--full", "--user", "root", check=False)
                deadline = time.monotonic() + timeout
                while self.jobs() and time.monotonic() < deadline:
                    time.sleep(0.2)
            except (RuntimeError, subprocess.TimeoutExpired):
                pass
        for name in ("slurmd", "slurmctld", "munged"):
            proc = self.procs.get(name)
            if proc is None or proc.poll() is not None:
                continue
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        self.procs.clear()
        for log in self._logs:
            log.close()
        self._logs.clear()
        self._kill_leftovers()

    def processes(self) -> list:
        """Processes of this cluster's jobs (psutil.Process): job steps (`slurmstepd`) and what
        the jobs started, known by this cluster's `SLURM_CONF` in their environment."""
        import psutil

        mine = str(self.conf)
        found = []
        for proc in psutil.process_iter(["pid"]):
            if proc.pid == os.getpid() or proc.pid in {p.pid for p in self.procs.values()}:
                continue
            try:
                env = proc.environ()
                if env.get("SLURM_CONF") == mine and (
                    "SLURM_JOB_ID" in env or proc.name() == "slurmstepd"
                ):
                    found.append(proc)
            except psutil.Error:
                continue
        return found

    def _kill_leftovers(self) -> None:
        import psutil

        me = psutil.Process()
        ours = {p.pid for p in me.children(recursive=True)}  # e.g. a test's own clients
        left = [p for p in self.processes() if p.pid not in ours]
        for proc in left:
            try:
                proc.kill()
            except psutil.Error:
                pass
        psutil.wait_procs(left, timeout=5)

    # -- client commands ----------------------------------------------------------------------
    def command(self, *args: str, check: bool = True) -> str:
        """Run a SLURM client command (`squeue`, `scancel`, ...) against this cluster."""
        done = subprocess.run(
            [_which(args[0]), *args[1:]],
            env={**os.environ, **self.environ()},
            capture_output=True,
            text=True,
            timeout=30,
        )
        if check and done.returncode != 0:
            raise RuntimeError(f"{' '.join(args)}: {done.stderr.strip() or done.stdout.strip()}")
        return done.stdout

    def _controller_up(self) -> bool:
        try:
            return bool(self.command("scontrol", "ping", check=False).count("UP"))
        except subprocess.TimeoutExpired:
            return False

    def node_state(self) -> str:
        out = self.command("sinfo", "-h", "-n", NODE, "-o", "%T", check=False).strip()
        return out.rstrip("*~#")

    def jobs(self) -> list[dict]:
        """Jobs in the queue (pending or running): [{"id", "name", "state"}]."""
        out = self.command("squeue", "-h", "-o", "%i|%j|%T")
        return [
            dict(zip(("id", "name", "state"), line.split("|"), strict=True))
            for line in out.splitlines()
            if line.strip()
        ]

    def job_count(self) -> int:
        """Jobs the controller knows of, queued or recently ended (within MinJobAge)."""
        out = self.command("scontrol", "-o", "show", "jobs", check=False)
        return sum(1 for line in out.splitlines() if line.startswith("JobId="))
