"""The README's result tables are copies of the committed full runs in results/."""

import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def rows(lines):
    """Data rows of the markdown tables in ``lines``, as lists of stripped cells."""
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in lines
            if line.startswith("|") and not set(line) <= set("|- \n")]


def key(name: str) -> str:
    return name.lower().split()[0]


def readme_tables():
    """(results file, data rows) for each table in the README's Results section, the
    file being the last ``results/*.md`` linked before the table."""
    text = open(os.path.join(ROOT, "README.md")).read()
    section = text.split("\n## Results\n", 1)[1].split("\n## ", 1)[0]
    tables, source, block = [], None, []
    for line in section.splitlines() + [""]:
        if line.startswith("|"):
            block.append(line)
            continue
        if block:
            tables.append((source, rows(block[1:])))
            block = []
        links = re.findall(r"\((results/[\w.]+\.md)\)", line)
        source = links[-1] if links else source
    return tables


def test_every_readme_result_table_matches_its_results_file():
    tables = readme_tables()
    assert len(tables) >= 2
    for source, data in tables:
        assert source is not None and data
        committed = {key(r[0]): r for r in rows(open(os.path.join(ROOT, source)).read().splitlines())}
        for row in data:
            assert key(row[0]) in committed, f"README row {row[0]!r} is not in {source}"
            missing = [c for c in row[1:] if c not in committed[key(row[0])]]
            assert not missing, f"README row {row[0]!r}: {missing} not in {source}'s row {committed[key(row[0])]}"
