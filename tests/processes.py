"""Starting the command-line tools in processes of their own (to be killed or interrupted)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli_process(args, **popen):
    """recsm-run in a process of its own, from the project root."""
    code = f"import sys; from recsm_export.cli.run import main; sys.argv[1:] = {[str(a) for a in args]!r}; main()"
    return subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.DEVNULL, **popen)
