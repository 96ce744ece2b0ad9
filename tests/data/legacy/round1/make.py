"""Make the round-1 legacy fixtures (run once with the code of commit c2690b3; kept as a record)."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from assemblage import ImageCanvas, ObjectLibrary, Population, assemble
from assemblage.defaults import bundled_image
from assemblage.store import Store
from assemblage.studio.session import StudioSession, StudioSettings

out = Path(sys.argv[1])
shutil.rmtree(out, ignore_errors=True)
out.mkdir(parents=True)
img = Image.open(bundled_image("astronaut")).convert("RGB").resize((64, 64), Image.LANCZOS)
img.save(out / "input.png")
pop = Population.random(9, seed=11)
pop.save(out / "population")
nxt = pop.breed([2, 5], keep=[5], lock=["x"], replicate=(3, "rotation"), seed=12)
nxt.save(out / "population-1")
canvas = ImageCanvas.open(out / "input.png")
a = assemble(nxt[4], canvas, ObjectLibrary.default(), n=24)
a.save(out / "objects.npz")
store = Store(out / "store")
s = StudioSession.open(
    store, "legacy", input_path=out / "input.png", settings=StudioSettings(seed=21, n=32)
)
s.toggle_parent(1)
s.toggle_parent(4)
s.toggle_keep(4)
s.set_evolving(["type", "rotation", "size", "y"])
g1 = s.breed(seed=22)
s.toggle_parent(0)
s.toggle_parent(7)
g2 = s.breed(seed=23)
s.goto(g1)
s.toggle_parent(3)
s.toggle_parent(6)
s.set_replicate(6, "size")
g3 = s.breed(seed=24)  # a branch from generation 1
s.toggle_parent(2)
rid = store.add_render(s.id, g3, 2, s.population[2].id, 64, 48, "draft")
store.finish_render(rid, "failed", message="interrupted")
doc = store.export_session("legacy")
(out / "session.json").write_text(json.dumps(doc, indent=1))
store.close()
expect = {
    "commit": "c2690b3",
    "population": [g.id for g in pop],
    "population-1": [g.id for g in nxt],
    "objects": {
        "count": int(a.count),
        "genome": nxt[4].id,
        "n": 24,
        "position_sum": float(np.float64(a.position.sum())),
        "kind_sum": int(a.kind.sum()),
    },
    "store": {
        "session": "legacy",
        "generations": 4,
        "current": g3,
        "current_selection": {
            "parents": list(s.selection.parents),
            "keep": list(s.selection.keep),
            "locked": list(s.selection.locked),
        },
        "current_ids": [g.id for g in s.population],
    },
}
(out / "expected.json").write_text(json.dumps(expect, indent=1))
print(expect)
