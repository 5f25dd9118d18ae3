"""Writes the generator reference fixtures of ``tests/scene/test_reference.py``.

Run once with the version to freeze (``generator_reference.json`` names the commit the files
were written at)::

    PYTHONPATH=<checkout> .venv/bin/python tests/scene/data/make_reference.py tests/scene/data
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import maple
from maple.scene.generator import generate_scene
from maple.scene.io import dumps, save_scene

CASES = [  # (type, seed, duration_s, reject_unsafe, also saved as a file)
    ("SignalizedJunctionRightTurn", 996035495, 15.0, True, True),  # re-drawn (red-light run)
    ("SignalizedJunctionRightTurn", 996035495, 15.0, False, False),  # its raw first draw
    ("HighwayExit", 5, 15.0, True, True),
    ("HardBreakRoute", 5, 9.0, True, True),
    ("HighwayCutIn", 5, 15.0, True, False),
    ("Accident", 5, 15.0, True, False),
    ("DynamicObjectCrossing", 5, 15.0, True, False),
    ("T_Junction", 5, 15.0, True, False),
    ("MergerIntoSlowTraffic", 5, 15.0, True, False),
    ("ParkingCutIn", 5, 15.0, True, False),
    ("PedestrianCrossing", 5, 15.0, True, False),
    ("OppositeVehicleRunningRedLight", 5, 15.0, True, False),
    ("YieldToEmergencyVehicle", 5, 15.0, True, False),
]


def main(out: Path) -> None:
    rows = []
    for t, sd, dur, rej, save in CASES:
        sc = generate_scene(t, sd, duration_s=dur, reject_unsafe=rej)
        row = {"scenario_type": t, "seed": sd, "duration_s": dur, "reject_unsafe": rej,
               "sha256": hashlib.sha256(dumps(sc).encode()).hexdigest(),
               "agents": sc.agents.num_agents}
        if save:
            row["file"] = f"{t}-{sd}{'' if rej else '-raw'}.json.gz"
            save_scene(sc, out / row["file"])
        rows.append(row)
    root = Path(maple.__file__).parents[1]
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    doc = {"generated_at_commit": commit,
           "hash_of": "sha256 of maple.scene.io.dumps(scene) (UTF-8)", "scenes": rows}
    (out / "generator_reference.json").write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
