"""Child processes (POV-Ray, the xatlas worker) that die with their parent and run in a session
of their own, started without `preexec_fn` (which is unsafe in a process with threads).

On Linux the command is run through util-linux's `setpriv --pdeathsig KILL`, which asks the
kernel to kill the child when the thread that started it ends (the parent process killed, the
studio stopped); `start_new_session` puts the child in its own process group, so `kill_group`
ends it with everything it started, and a Ctrl-C in the terminal reaches only the parent, which
then ends its children itself. Elsewhere (or without `setpriv`) the command runs as it is.
"""

from __future__ import annotations

import functools
import os
import shutil
import signal
import subprocess
import sys


@functools.cache
def _setpriv() -> str | None:
    if not sys.platform.startswith("linux"):
        return None
    exe = shutil.which("setpriv")
    if exe is None:
        return None
    try:
        done = subprocess.run(
            [exe, "--pdeathsig", "KILL", "--", "true"],
            capture_output=True,
            stdin=subprocess.DEVNULL,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return exe if done.returncode == 0 else None


def dies_with_parent(args: list[str]) -> list[str]:
    """`args` as a command line whose process the kernel kills when its parent dies."""
    setpriv = _setpriv()
    return [setpriv, "--pdeathsig", "KILL", "--", *args] if setpriv else list(args)


def start(args: list[str], **popen) -> subprocess.Popen:
    """`subprocess.Popen` of `args` in a new session, killed when this process dies."""
    return subprocess.Popen(dies_with_parent(args), start_new_session=True, **popen)


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the child's process group (it and whatever it started), then reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


def run(args: list[str], *, timeout: float | None, **popen) -> subprocess.CompletedProcess:
    """Like `subprocess.run(args, timeout=, capture_output=True)`, in a new session, killed with
    its group on timeout, on an interrupt or when this process dies."""
    proc = start(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, **popen)
    try:
        out, err = proc.communicate(timeout=timeout)
    except BaseException:  # TimeoutExpired, KeyboardInterrupt: nothing may outlive the call
        kill_group(proc)
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
