"""What the experiment scripts share: running a stage in its own process."""

from __future__ import annotations

import subprocess
import sys


def run(*args):
    """``python -m dreamjax <args>`` in a subprocess, echoed first; raises on failure."""
    print("$ python -m dreamjax " + " ".join(args), flush=True)
    subprocess.run([sys.executable, "-m", "dreamjax", *args], check=True)
