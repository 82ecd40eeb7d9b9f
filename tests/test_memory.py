import json
import os
import subprocess
import sys

import pytest

from dreamjax import __main__ as cli
from dreamjax import memory

# In a fresh process: apply the settings (or not), then allocate, fill and free a
# 64 MiB array four times in a new thread (as XLA's threads do), counting page faults.
PROBE = """
import json, resource, threading, numpy as np
from dreamjax import memory
applied, faults = memory.keep_freed_memory(), []
def work():
    for _ in range(4):
        r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        a = np.empty(1 << 24, np.float32); a.fill(1.0); del a
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
t = threading.Thread(target=work); t.start(); t.join()
print(json.dumps({"applied": applied, "faults": faults}))
"""


def probe(**env):
    out = subprocess.run([sys.executable, "-c", PROBE], env={**os.environ, **env}, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout)


@pytest.mark.skipif(sys.platform != "linux", reason="glibc's mallopt")
def test_kept_memory_is_reused_without_page_faults():
    kept = probe(DREAMJAX_MALLOC="")
    system = probe(DREAMJAX_MALLOC="system")
    assert kept["applied"] and not system["applied"]
    assert max(kept["faults"][1:]) < 10  # the freed block is reused
    assert min(system["faults"]) >= 20  # glibc's defaults map and fault it in on every allocation


def test_the_cli_applies_the_settings_before_any_stage(monkeypatch, tmp_path, capsys):
    calls = []
    monkeypatch.setattr(memory, "keep_freed_memory", lambda: calls.append("malloc"))
    assert cli.main(["show", str(tmp_path / "missing"), "--out", str(tmp_path / "x.png")]) == 2
    assert calls == ["malloc"]
    assert "missing" in capsys.readouterr().err
