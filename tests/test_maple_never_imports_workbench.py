"""``maple/`` never imports ``workbench/`` (issue 14, item 9): importing every module of the
library, the CLIs included, leaves ``workbench`` out of ``sys.modules``
(tests/test_import_graph.py checks the import statements themselves)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = r"""
import importlib, json, pkgutil, sys
import maple
failed = {}
names = ["maple"]
for m in pkgutil.walk_packages(maple.__path__, "maple."):
    names.append(m.name)
for name in names:
    try:
        importlib.import_module(name)
    except Exception as e:  # an optional extra that is not installed
        failed[name] = repr(e)
print(json.dumps({"modules": names, "failed": failed,
                  "workbench": sorted(m for m in sys.modules if m.split(".")[0] == "workbench")}))
"""


def test_no_maple_module_imports_workbench():
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert "maple.cli_eval" in got["modules"] and "maple.cli_train" in got["modules"]
    assert "maple.cli_eval" not in got["failed"] and "maple.eval.observers" not in got["failed"]
    assert len(got["failed"]) < len(got["modules"]) / 4, got["failed"]
    assert got["workbench"] == []

