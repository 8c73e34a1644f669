"""Starting the command-line tools in processes of their own (to be killed or interrupted)."""

import os
import signal
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _default_signals() -> None:
    # A test run started in the background by a non-interactive shell inherits SIGINT ignored, and so would the tool:
    # Python then raises no KeyboardInterrupt. The tests send Ctrl-C as a terminal would, to a tool that hears it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def cli_process(args, **popen):
    """recsm-run in a process of its own, from the project root."""
    code = f"import sys; from recsm_export.cli.run import main; sys.argv[1:] = {[str(a) for a in args]!r}; main()"
    return subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.DEVNULL, preexec_fn=_default_signals, **popen)
