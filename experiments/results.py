"""What every experiment writes: ``results/<name>.md`` and ``results/<name>.json``.

    write(Result(name="table3_dream_learning", title=..., command=..., recipe=..., seeds=[0, 1],
                 table=markdown_table(header, rows), data={...}, orderings=[Ordering(...)]), root="results")

The markdown holds the table (our numbers beside the paper's), the paper's orderings
stated as met or not with their numbers, the command, the recipe, the seeds, the
commit and the machine (CPU model, cores, instruction set, JAX devices); the JSON
holds the same and every number. Full runs write to ``results/`` (committed); a
``--quick`` run writes beside its run folders unless told otherwise, so that it never
overwrites a full run's results.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import platform
import subprocess

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@dataclasses.dataclass(frozen=True)
class Ordering:
    """One of the paper's claims about a table (``claim``), whether our numbers meet
    it, and the numbers that decide it (``evidence``)."""

    claim: str
    met: bool
    evidence: str


@dataclasses.dataclass(frozen=True)
class Result:
    name: str
    title: str
    command: str
    recipe: str
    seeds: list
    table: str
    data: dict
    orderings: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)
    quick: bool = False


def machine() -> dict:
    """The CPU model, its logical cores, the vector instruction sets it offers and
    JAX's devices."""
    import jax

    model, flags = platform.processor() or "unknown CPU", set()
    try:
        for line in open("/proc/cpuinfo"):
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
    except OSError:
        pass
    isa = [f for f in ("avx512f", "avx2", "avx", "sse4_2", "neon") if f in flags]
    return {"cpu": model, "cores": os.cpu_count(), "instruction_sets": isa,
            "devices": [f"{d.platform}:{d.device_kind}" for d in jax.devices()]}


def commit() -> str:
    """The checkout's commit, with ``+changes`` where its files differ from it."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


STARTED_AT = commit()  # an experiment imports this module as it starts


def markdown_table(header: list, rows: list) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def spread(values, scale: float = 1.0, digits: int = 1, unit: str = "") -> str:
    """``mean<unit> +- std (a / b / c)`` of ``values`` x ``scale``; ``n/a`` where there are none."""
    import numpy as np

    x = np.array([v for v in values if v is not None], float) * scale
    if not len(x):
        return "n/a"
    if len(x) == 1:
        return f"{x[0]:.{digits}f}{unit}"
    members = " / ".join(f"{v:.{digits}f}" for v in x)
    return f"{x.mean():.{digits}f}{unit} +- {x.std():.{digits}f} ({members})"


def write(result: Result, root: str) -> tuple[str, str]:
    """Write ``root/<name>.md`` and ``root/<name>.json``; returns their paths. The commit
    is the checkout's when the experiment started (:data:`STARTED_AT`), not when it ended."""
    os.makedirs(root, exist_ok=True)
    about = {"command": result.command, "recipe": result.recipe, "seeds": list(result.seeds), "commit": STARTED_AT,
             "machine": machine(), "date": datetime.date.today().isoformat(), "quick": result.quick}
    md = [f"# {result.title}", ""]
    if result.quick:
        md += ["**A `--quick` run** (tiny recording and model): it checks the pipeline, not the paper's numbers.", ""]
    md += [result.table, ""]
    if result.orderings:
        md += ["The paper's orderings:", ""]
        md += [f"- {'met' if o.met else '**not met**'}: {o.claim} ({o.evidence})" for o in result.orderings]
        md += [""]
    md += [f"- {n}" for n in result.notes] + ([""] if result.notes else [])
    m = about["machine"]
    md += [f"Command: `{result.command}`", "",
           f"Recipe `{result.recipe}`, seeds {', '.join(map(str, result.seeds))}; commit `{about['commit']}`, "
           f"{about['date']}; {m['cpu']}, {m['cores']} cores ({', '.join(m['instruction_sets']) or 'no AVX'}), "
           f"JAX devices {', '.join(m['devices'])}.", ""]
    md_path, json_path = os.path.join(root, f"{result.name}.md"), os.path.join(root, f"{result.name}.json")
    with open(md_path, "w") as fh:
        fh.write("\n".join(md))
    with open(json_path, "w") as fh:
        json.dump({**about, "title": result.title, "orderings": [dataclasses.asdict(o) for o in result.orderings],
                   "notes": list(result.notes), "data": result.data}, fh, indent=2)
    return md_path, json_path
