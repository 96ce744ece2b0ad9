"""Cluster files of the render farm: reading, validating (errors name the key), dask-jobqueue,
and the farm's TLS settings.

A file holds dask-jobqueue's keyword arguments for HTCondor (the paper's Condor) or SLURM, at the
top level or in a table named after the kind, plus assemblage's own keys (`OWN_KEYS`). dask and
dask-jobqueue are imported at first use; a missing one fails with a hint.

A security file (TOML) names the PEM files of a TLS farm, relative to the file: `ca` (the
certificate authority that signed every certificate of the farm), `cert` (the certificate this
side presents) and `key` (its private key; may be left out when `cert` holds it). It is read
into Dask's `Security` (`read_security`) for a `tls://` scheduler, and a cluster file's
`security` key (such a file's name, or the same keys as a table) makes a jobqueue cluster speak
TLS between its scheduler, its workers and this client. Dask unpickles results, so a farm that
is reachable by others must use TLS.
"""

from __future__ import annotations

import inspect
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from assemblage.fileio import read_text, toml
from assemblage.render.povray import RenderError

#: Cluster kinds of dask-jobqueue and their classes.
JOBQUEUE = {"htcondor": "HTCondorCluster", "slurm": "SLURMCluster"}
#: Keys of a cluster configuration file read by assemblage itself (the rest go to dask-jobqueue).
OWN_KEYS = {
    "jobs": "number of batch jobs to submit (default 1)",
    "worker_timeout": "seconds to wait for the first worker (default 600)",
    "security": "TLS of the farm: a security file's name or a table of ca, cert, key",
}
#: Keys of a security file, each the name of a PEM file relative to it.
SECURITY_KEYS = {
    "ca": "certificate authority that signed the farm's certificates",
    "cert": "certificate this side presents",
    "key": "private key of that certificate (optional when cert holds it)",
}


def _jobqueue_class(kind: str):
    name = JOBQUEUE.get(str(kind).lower())
    if name is None:
        raise RenderError(f"cluster {kind!r}: expected {' or '.join(JOBQUEUE)}")
    try:
        dask_jobqueue = _import_jobqueue()
    except ImportError:
        raise RenderError(
            f"--cluster {kind} needs dask-jobqueue: pip install 'assemblage[cluster]' "
            "(or pip install dask-jobqueue)"
        ) from None
    return getattr(dask_jobqueue, name)


def _import_jobqueue():
    """Import dask_jobqueue, keeping this process's Ctrl-C: its `runner` module replaces the
    SIGINT handler with a silent `sys.exit()` when imported (exit status 0, no cleanup message),
    and cannot be imported off the main thread the first time."""
    if "dask_jobqueue" in sys.modules and sys.modules["dask_jobqueue"] is not None:
        return sys.modules["dask_jobqueue"]
    if threading.current_thread() is not threading.main_thread():
        try:
            import dask_jobqueue
        except ValueError:  # signal.signal off the main thread
            raise RenderError(
                "dask-jobqueue must be imported on the main thread first: read the cluster "
                "file there (read_cluster_config) before rendering from a thread"
            ) from None
        return dask_jobqueue
    previous = signal.getsignal(signal.SIGINT)
    try:
        import dask_jobqueue
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return dask_jobqueue


def cluster_keys(kind: str) -> set[str]:
    """Keys a `kind` configuration may hold: the jobqueue class's and its job's parameters."""
    cls = _jobqueue_class(kind)
    from dask_jobqueue.core import Job, JobQueueCluster

    names: set[str] = set()
    for fn in (JobQueueCluster.__init__, cls.job_cls.__init__, Job.__init__):
        names |= {
            p.name
            for p in inspect.signature(fn).parameters.values()
            if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)
        }
    return (
        names
        - {
            "self",
            "job_cls",
            "loop",
            "asynchronous",
            "scheduler_cls",
            "scheduler",
            "n_workers",
            "security",
            "config_name",
            "name",
        }
    ) | set(OWN_KEYS)


def read_cluster_config(kind: str, path: str | os.PathLike) -> dict:
    """Read and validate a cluster configuration file (.toml, .yaml or .yml).

    The file holds dask-jobqueue's keyword arguments (`cores`, `memory`, `processes`, `queue`,
    `walltime`, `job_extra_directives`, `scheduler_options`, ...) at the top level or in a table
    named after the kind (`[htcondor]`), plus `jobs` (how many batch jobs to submit).
    """
    path = Path(path)
    text = read_text(path, "cluster configuration file", error=RenderError)
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            data = toml().loads(text)
        elif suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            raise RenderError(f"{path}: a cluster configuration is a .toml, .yaml or .yml file")
    except RenderError:
        raise
    except Exception as e:  # the parsers' own errors name the line
        raise RenderError(
            f"{path}: not valid {suffix[1:].upper()}: {str(e).splitlines()[0]}"
        ) from None
    return validate_cluster_config(kind, data, where=str(path), base=path.parent)


def validate_cluster_config(
    kind: str, data, *, where: str = "cluster configuration", base: Path | None = None
) -> dict:
    """Check a configuration mapping's keys and values; returns the kind's settings (a new dict)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise RenderError(f"{where}: expected a table of settings, found {type(data).__name__}")
    kind = str(kind).lower()
    section = data.get(kind)
    if isinstance(section, dict):
        data = section
    allowed = cluster_keys(kind)
    out = {}
    for key, value in data.items():
        if key not in allowed:
            raise RenderError(
                f"{where}: unknown {kind} setting {key!r} (allowed: {', '.join(sorted(allowed))})"
            )
        if key == "security":
            out[key] = _security_setting(where, value, Path.cwd() if base is None else base)
            continue
        out[key] = _check_value(where, kind, key, value)
    for key in ("cores", "memory"):
        if key not in out and jobqueue_default(kind, key) is None:
            raise RenderError(f'{where}: {kind} needs {key!r} (e.g. cores = 4, memory = "8GB")')
    return out


#: SLURM's time limit formats: minutes, MM:SS, HH:MM:SS, D-HH, D-HH:MM, D-HH:MM:SS.
_SLURM_TIME = re.compile(r"^(\d+(:\d{1,2}){0,2}|\d+-\d{1,2}(:\d{1,2}){0,2})$")
#: Settings that dask-jobqueue takes as a table (HTCondor submit-file attributes).
_TABLES = {("htcondor", "job_extra_directives"), ("htcondor", "job_extra")}


def _check_value(where: str, kind: str, key: str, value):
    def bad(expected: str):
        return RenderError(f"{where}: {key} = {value!r} is not {expected}")

    if (kind, key) in _TABLES:
        if not (
            isinstance(value, dict)
            and all(isinstance(v, (str, int, float, bool)) for v in value.values())
        ):
            raise bad('a table of submit-file attributes, e.g. { "+MyGroup" = "render" }')
        return value
    if key in ("cores", "processes", "jobs"):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise bad("a whole number ≥ 1")
    elif key in ("memory", "disk"):
        from dask.utils import parse_bytes

        try:
            if isinstance(value, bool) or parse_bytes(value) <= 0:
                raise ValueError
        except (ValueError, TypeError):
            raise bad('a size such as "8GB"') from None
    elif key in ("worker_timeout", "death_timeout"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0:
            raise bad("a number of seconds > 0")
    elif key == "walltime" and kind == "slurm":
        if not (isinstance(value, str) and _SLURM_TIME.match(value.strip())):
            raise bad('a SLURM time limit such as "01:00:00", "90" (minutes) or "1-12:00:00"')
    elif key in ("scheduler_options", "worker_extra_args_dict"):
        if not isinstance(value, dict):
            raise bad("a table")
    elif key.endswith(("_directives", "_args", "_prologue", "_epilogue")) or key in (
        "job_script_prologue",
    ):
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            raise bad("a list of strings")
    elif not isinstance(value, (str, int, float, bool, list, dict)) and value is not None:
        raise bad("a string, number, list or table")
    return value


def jobqueue_default(kind: str, key: str):
    """dask-jobqueue's configured default of `key` for `kind` (None when there is none)."""
    import dask.config

    return dask.config.get(f"jobqueue.{kind}.{key}", None)


def jobqueue_cluster(kind: str, settings: dict):
    """The dask-jobqueue cluster object for `settings` (validated), without submitting any job.

    Its `job_script()` shows the batch script each job will run.
    """
    cls = _jobqueue_class(kind)
    security = settings.get("security")
    settings = {k: v for k, v in settings.items() if k not in OWN_KEYS}
    if security is not None:
        settings["security"] = security  # dask-jobqueue then speaks tls:// throughout
    try:
        return cls(**settings)
    except (ValueError, TypeError, KeyError) as e:
        raise RenderError(f"{kind} cluster: {e}") from None


#: What SLURM's refusals of a job script are about: (words of sbatch's message, the key).
_REFUSALS = (
    ("partition", "queue"),
    ("account", "account"),
    ("time limit", "walltime"),
    ("memory", "memory"),
    ("node configuration", "cores, processes and memory"),
    ("qos", "job_extra_directives"),
)


def check_submission(kind: str, cluster, *, where: str = "cluster configuration") -> None:
    """Ask the batch system whether it would run `cluster`'s job, submitting nothing.

    SLURM: `sbatch --test-only` on the job script (partition, account, time limit, cores and
    memory checked against the cluster's limits); a refusal is one line that names the
    setting it concerns. HTCondor has no such test: its jobs are checked when submitted.
    """
    if str(kind).lower() != "slurm":
        return
    sbatch = shutil.which("sbatch")
    if sbatch is None:
        raise RenderError(
            "--cluster slurm needs SLURM's sbatch on PATH (run on a machine of the cluster, "
            "e.g. its login node)"
        )
    with tempfile.TemporaryDirectory(prefix="assemblage-sbatch-") as tmp:
        script = Path(tmp) / "job.sh"
        script.write_text(cluster.job_script())
        try:
            done = subprocess.run(
                [sbatch, "--test-only", str(script)],
                capture_output=True,
                text=True,
                timeout=60,
                stdin=subprocess.DEVNULL,
            )
        except subprocess.TimeoutExpired:
            raise RenderError("sbatch --test-only did not answer within 60 s") from None
    if done.returncode == 0:
        return
    lines = (done.stderr.strip() or done.stdout.strip() or "no reason given").splitlines()
    message = lines[-1].removeprefix("sbatch: error: ").strip()
    about = next((key for words, key in _REFUSALS if words in message.lower()), None)
    hint = f" (check {about})" if about else ""
    raise RenderError(f"{where}: SLURM refuses the job{hint}: {message}")


def cluster_settings(kind: str, config: str | os.PathLike | dict) -> dict:
    """Validated settings of a `kind` cluster from a configuration file or a mapping."""
    if isinstance(config, dict):
        return validate_cluster_config(kind, config)
    return read_cluster_config(kind, config)


def worker_threads(kind: str, settings: dict) -> int:
    """Worker threads the batch jobs of `settings` give: jobs × cores."""
    cores = int(settings.get("cores") or jobqueue_default(kind, "cores") or 1)
    return int(settings.get("jobs", 1)) * cores


# -- TLS ------------------------------------------------------------------------------------
def read_security(path: str | os.PathLike):
    """Dask's `Security` from a security file (TOML: `ca`, `cert`, `key`), or a RenderError
    naming the file and the key that is wrong."""
    path = Path(path)
    text = read_text(path, "security file", error=RenderError)
    if path.suffix.lower() != ".toml":
        raise RenderError(f"{path}: a security file is a .toml file")
    try:
        data = toml().loads(text)
    except Exception as e:  # tomllib.TOMLDecodeError names the line
        raise RenderError(f"{path}: not valid TOML: {str(e).splitlines()[0]}") from None
    return security_from(data, base=path.parent, where=str(path))


def security_from(data, *, base: Path, where: str = "security settings"):
    """Dask's `Security` (TLS required) from a mapping of `SECURITY_KEYS` to PEM file names
    relative to `base`; every file must exist and hold PEM text."""
    if not isinstance(data, dict):
        raise RenderError(f"{where}: expected a table of ca, cert and key")
    unknown = set(data) - set(SECURITY_KEYS)
    if unknown:
        raise RenderError(
            f"{where}: unknown security setting {sorted(unknown)[0]!r} "
            f"(allowed: {', '.join(SECURITY_KEYS)})"
        )
    for key in ("ca", "cert"):
        if key not in data:
            raise RenderError(f"{where}: security needs {key!r} ({SECURITY_KEYS[key]})")
    files = {}
    for key, value in data.items():
        if not isinstance(value, str) or not value:
            raise RenderError(f"{where}: {key} must be the name of a PEM file")
        file = Path(base) / value
        try:
            head = file.read_bytes()[:1_000_000] if file.is_file() else None
        except OSError:
            head = None
        if head is None:
            raise RenderError(f"{where}: {key} = {value!r}: no such file")
        if b"-----BEGIN " not in head:
            raise RenderError(f"{where}: {key} = {value!r} is not a PEM file")
        files[key] = str(file)
    try:
        from distributed import Security
    except ImportError:
        raise RenderError("the render farm needs Dask: pip install 'dask[distributed]'") from None
    cert, key = files["cert"], files.get("key")
    roles = {f"tls_{role}_cert": cert for role in ("client", "scheduler", "worker")}
    if key is not None:
        roles |= {f"tls_{role}_key": key for role in ("client", "scheduler", "worker")}
    return Security(tls_ca_file=files["ca"], require_encryption=True, **roles)


def _security_setting(where: str, value, base: Path):
    """A cluster file's `security`: a security file's name (relative to `base`) or a table."""
    if isinstance(value, str):
        return read_security(Path(base) / value)
    return security_from(value, base=base, where=f"{where}: security")
