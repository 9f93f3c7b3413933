"""The reader pages' hand-written lines that change when the ten-seed Table 1 of the 12 s world
replaces the 15 s world's (run once from the repository root, after scripts/finish_table1.sh):
the README's and the results page's boxes, the results page's Table 1 command, two History
entries and world.md's line on the worlds. None of it depends on the test's numbers; the
Open questions do, and are left to write by hand once the table is read."""

from pathlib import Path

R = Path("README.md")
s = R.read_text()
i = s.index("> **The table below comes from darl's 15 s world.**")
j = s.index("<!-- TABLE1 -->")
s = (
    s[:i]
    + """> **The table below is the 12 s world's, over ten training seeds.** An audit against the
> authors' code ([docs/spec.md §12](docs/spec.md#12-audit-against-the-reference-code)) found
> that the reference moves the bodies 12 s per step (darl had moved them 15 s), clips the
> position rate inside the step, trains its critics with a Huber loss and its temperature in
> log α, places Stage I obstacles uniform in radius and ends the whole episode at a 40 m
> leash. darl does all of that, in both presets: the 12 s world. Every job of the table left a
> record in `src/darl/data/records/quick/`, so a fresh clone writes the table again without
> training, and `darl evaluate --evader zoo:quick/DARL/seed0 --adversaries experts` replays a
> cell. The experts' controller is the one calibrated in the 15 s world (no controller
> retrained for the 12 s world met the targets). The reference's one-octant point clouds,
> which darl does not copy, make the game much easier: the `sensed-reactive` rule passes the
> experts in 82.3% of the episodes with them and 35.8% with whole spheres, so the paper's
> rates and darl's are not comparable cell for cell. The 15 s world's three-seed table is in
> the [results page's History](docs/results.md#history).

"""
    + s[j:]
)
s = s.replace(
    "With the paper's learner\n  settings, every learned evader of the 15 s world stayed at 0–3% (the table's last column).",
    "With the paper's learner\n  settings, every learned evader of the 15 s world stayed at 0–3%\n  ([History](docs/results.md#history)).",
)
R.write_text(s)

P = Path("docs/results.md")
s = P.read_text()
i = s.index("> **Table 1 on this page comes from the 15 s world")
j = s.index("The lab notebook, [notebook.md]")
s = (
    s[:i]
    + """> **Table 1 on this page is the 12 s world's, over ten training seeds.** An audit against
> the authors' code ([spec.md §12](spec.md#12-audit-against-the-reference-code)) brought darl
> to the reference's system, the 12 s world: 12 s per step, the reference's speed governor,
> the Huber critic loss, the temperature on log α, Stage I obstacles uniform in radius and a
> 40 m leash that ends the episode (the full list:
> [notebook.md](notebook.md#the-references-system-2026-12-24-the-world-and-the-learner-as-its-code-ran-them)).
> Table 1 and the settings beyond the paper are measured there; the 15 s world's Table 1 is in
> [History](#history).

"""
    + s[j:]
)
old = s[
    s.index("```bash\ndarl reproduce --preset quick --seeds 3 --expert-speeds none") : s.index(
        "against the test experts (the same numbers as the README's Table 1):"
    )
]
s = s.replace(
    old,
    """```bash
darl reproduce --preset quick --seeds 10 --out OUT --records src/darl/data/records/quick
```

All six methods, ten training seeds, 610 jobs (490 validation jobs first, then the 120 test
jobs, read once); with the committed records a clone trains nothing and writes the report to
`OUT/report/`. The jobs ran with the code of `e98efe4`; this commit plans the same jobs with
the same inputs, so every record counts as done (`tests/test_records.py` checks it). Success %
""",
)
P.write_text(s)
print("done; now: Open questions, History, spec §11 rows, world.md, index.md")

W = Path("docs/world.md")
s = W.read_text()
old = """darl moved the bodies 15 s per step (5 substeps): the results page's three-seed Table 1
  comes from that 15 s world; its settings beyond the paper and the ten-seed Table 1 are
  measured in the 12 s world."""
assert old in s
s = s.replace(
    old,
    """darl moved the bodies 15 s per step (5 substeps): the three-seed Table 1 of the results
  page's History comes from that 15 s world; the results page's ten-seed Table 1 and its
  settings beyond the paper are measured in the 12 s world.""",
)
W.write_text(s)

P = Path("docs/results.md")
s = P.read_text()
old = """<a id="one-runs-final-weights-are-a-noisy-sample"></a>Table 1 of the 15 s world as
  recorded, its cross-play,"""
assert old in s
s = s.replace(
    old,
    """<a id="one-runs-final-weights-are-a-noisy-sample"></a>Table 1 of the 15 s world
  (3 training seeds, 2026-12-23; by mean DARL 53.5% > MA 48.3 > NSA 45.5 > BE 23.7 > SA 22.8 >
  EVADE 0.0, the `sensed-reactive` rule 93.7; with the paper's evader learner every learned
  evader at 0–3%; the numbers: `table1_15s_world` and `table1_paper_learner` in
  [data/results.json](data/results.json)), its cross-play,""",
)
P.write_text(s)
s = P.read_text()
old = "every learned evader at 0–3%, Table 1's last column above"
assert old in s
s = s.replace(old, "every learned evader of the 15 s world at 0–3%")
P.write_text(s)
