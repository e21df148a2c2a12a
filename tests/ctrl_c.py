"""What the Ctrl-C tests' children need: SIGINT at its default, whatever the shell left."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass


def default_ctrl_c() -> None:
    """For `subprocess.Popen(preexec_fn=...)`, in the child before exec: a shell that starts a
    job in the background ignores SIGINT for it, the child inherits that, and Python then
    installs no KeyboardInterrupt handler."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@dataclass
class Interrupted:
    """A child that was sent Ctrl-C: its exit status, output, and how long it took to stop."""

    returncode: int
    out: str
    err: str
    stopped_after_s: float


def interrupt(
    args: list[str], ready: Callable[[subprocess.Popen[str]], None], timeout_s: float = 30
) -> Interrupted:
    """Starts `args` with Ctrl-C at its default, waits for `ready(proc)` to return, sends SIGINT
    and collects the child; a child that does not stop is killed so it cannot go on loading
    the machine."""
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_ctrl_c
    )
    try:
        ready(proc)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=timeout_s)
        stopped_after_s = time.monotonic() - sent
    finally:
        proc.kill()
        proc.wait()
    return Interrupted(proc.returncode, out, err, stopped_after_s)
