"""What the Ctrl-C tests' children need: SIGINT at its default, whatever the shell left."""

from __future__ import annotations

import signal


def default_ctrl_c() -> None:
    """For `subprocess.Popen(preexec_fn=...)`, in the child before exec: a shell that starts a
    job in the background ignores SIGINT for it, the child inherits that, and Python then
    installs no KeyboardInterrupt handler."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
