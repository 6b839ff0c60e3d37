"""docs/benchmarks.md shows the benchmark tables as the commands wrote them: each marked block
equals its file under docs/bench/ (written by `python -m drift bench ... --out FILE`)."""

import re

from drift.paths import REPO_ROOT

BLOCK = re.compile(r"<!-- bench: (\S+) -->\n(.*?)<!-- end bench -->", re.S)


def test_every_benchmark_block_equals_its_generated_file():
    text = (REPO_ROOT / "docs" / "benchmarks.md").read_text()
    blocks = BLOCK.findall(text)
    assert blocks, "docs/benchmarks.md has no marked benchmark block"
    for path, body in blocks:
        generated = (REPO_ROOT / path).read_text()
        assert body.strip() == generated.strip(), f"the block of {path} differs from the file"


def _new_seconds(table_path, case):
    """The "new [s]" cell of ``case`` in a ``--baseline`` table (or the median of a plain one)."""
    lines = (REPO_ROOT / table_path).read_text().splitlines()
    header = next(line for line in lines if line.startswith("| case"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    col = cols.index("new [s]") if "new [s]" in cols else cols.index("median [s]")
    row = next(line for line in lines if line.startswith(f"| {case} "))
    return float([c.strip() for c in row.strip("|").split("|")][col])


def test_the_targets_verdicts_follow_from_the_tables():
    text = (REPO_ROOT / "docs" / "benchmarks.md").read_text()
    sections = [part.split("\n## ", 1)[0] for part in text.split("\n## Targets")[1:]]
    assert len(sections) == 2, "docs/benchmarks.md has its two targets sections"
    for section in sections:
        rows = [[c.strip() for c in line.strip("|").split("|")] for line in section.splitlines()
                if line.startswith("| ") and not line.startswith("| case") and "---" not in line]
        assert rows, "a targets section without targets"
        for case, target, table, verdict in rows:
            met = _new_seconds(table, case) <= float(target)
            assert verdict == ("met" if met else "not met"), f"{case}: the table says otherwise"


def _ratio(table_path, case):
    lines = (REPO_ROOT / table_path).read_text().splitlines()
    header = next(line for line in lines if line.startswith("| case"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    row = next(line for line in lines if line.startswith(f"| {case} "))
    return float([c.strip() for c in row.strip("|").split("|")][cols.index("new / old")])


def test_round_two_gains_most_where_the_per_step_work_was_most():
    """docs/benchmarks.md: the compiled roll-out gains most on bench-car-small, least on bench-car."""
    table = "docs/bench/2026-12-23-kernel-fused.md"
    small, car = _ratio(table, "bench-car-small J+dJ/dp"), _ratio(table, "bench-car J+dJ/dp")
    assert small < car < 1.0
