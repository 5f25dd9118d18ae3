"""Generated scenes stay byte-identical to reference files written by an earlier version,
whether generated one by one or stepped together in a batch (:func:`generate_batch`, the path
of :func:`~maple.scene.generator.generate_scenes`).

``data/generator_reference.json`` lists scenes (type, seed, duration, ``reject_unsafe``) with
the sha256 of their canonical JSON (:func:`maple.scene.io.dumps`) as generated at the commit
it names; three of them are also stored as ``.json.gz`` files (saved with
:func:`maple.scene.io.save_scene`) so that a mismatch can be located. The list includes a scene
that is re-drawn (its first draw runs a red light) and that first draw itself.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from maple.scene.generator import generate_batch, generate_scene
from maple.scene.io import dumps, load_scene

DATA = Path(__file__).parent / "data"
REFERENCE = json.loads((DATA / "generator_reference.json").read_text())["scenes"]


def _sha(scene) -> str:
    return hashlib.sha256(dumps(scene).encode()).hexdigest()


def _where_different(a, b) -> str:
    """A short description of the first difference between two scenes (for failures)."""
    sa, sb = a.agents.states, b.agents.states
    if sa.shape != sb.shape:
        return f"agent states {sa.shape} vs {sb.shape}"
    bad = np.argwhere(sa != sb)
    if len(bad):
        i, t, k = bad[0]
        return f"agent {a.agents.ids[i]} step {t} field {k}: {sa[i, t, k]} vs {sb[i, t, k]}"
    return "states equal; map, route or metadata differ"


def test_reference_files_match_their_hashes():
    saved = [r for r in REFERENCE if "file" in r]
    assert len(saved) >= 3
    assert any(not r["reject_unsafe"] for r in REFERENCE)
    for r in saved:
        assert _sha(load_scene(DATA / r["file"])) == r["sha256"], r["file"]


@pytest.mark.parametrize("ref", REFERENCE, ids=lambda r: f"{r['scenario_type']}-{r['seed']}"
                         + ("" if r["reject_unsafe"] else "-raw"))
def test_single_scene_matches_reference(ref):
    sc = generate_scene(ref["scenario_type"], ref["seed"], duration_s=ref["duration_s"],
                        reject_unsafe=ref["reject_unsafe"])
    if "file" in ref and _sha(sc) != ref["sha256"]:
        pytest.fail(_where_different(sc, load_scene(DATA / ref["file"])))
    assert _sha(sc) == ref["sha256"]


def test_batched_scenes_match_reference():
    """All reference scenes of one duration / re-draw setting in one batch (the re-drawn scene
    among them is re-drawn inside the batch), in the listed and in reversed order."""
    keys = sorted({(r["duration_s"], r["reject_unsafe"]) for r in REFERENCE})
    assert any(len([r for r in REFERENCE if (r["duration_s"], r["reject_unsafe"]) == k]) >= 8
               for k in keys)
    for dur, rej in keys:
        refs = [r for r in REFERENCE if (r["duration_s"], r["reject_unsafe"]) == (dur, rej)]
        for order in (refs, refs[::-1]):
            out = generate_batch([(r["scenario_type"], r["seed"]) for r in order],
                                 duration_s=dur, reject_unsafe=rej)
            for r, (sc, rep) in zip(order, out, strict=True):
                assert _sha(sc) == r["sha256"], (r["scenario_type"], r["seed"])
                assert sc.meta.seed == r["seed"] and rep["final"] is not None
    redrawn = [r for r in REFERENCE if r["seed"] == 996035495 and r["reject_unsafe"]][0]
    (_, rep), = generate_batch([(redrawn["scenario_type"], redrawn["seed"])])
    assert rep["attempts"] == 2 and rep["raw"]["red_light_runs"] == 1
    assert rep["final"]["red_light_runs"] == 0 and rep["final"]["collisions"] == 0
