"""MkDocs hook: the benchmark result tables, generated from ``benchmarks/results/`` at build time.

A page asks for a snapshot with a marker line ``<!-- results: NAME -->``. The hook replaces it with
the command and the date that produced ``benchmarks/results/NAME.json``, the table of ``NAME.md``
and the figures the JSON names, so the published figures are always the files in the repository.
A marker naming a missing snapshot fails the build.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files

RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results"
MARKER = re.compile(r"^<!-- results: ([\w.-]+) -->$", re.M)


def on_files(files: Files, config: Any) -> Files:
    """Publish the snapshot figures under ``results/``."""
    for png in sorted(RESULTS.glob("*.png")):
        files.append(File.generated(config, f"results/{png.name}", abs_src_path=str(png)))
    return files


def _command_from_index(name: str) -> str | None:
    """The command the results folder's README gives for a snapshot without one of its own."""
    index = RESULTS / "README.md"
    if not index.exists():
        return None
    for line in index.read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 2 and re.search(rf"`{re.escape(name)}\.", cells[0]):
            return cells[1].strip("`").split("` (")[0].strip("`")
    return None


def snapshot(name: str) -> str:
    """The Markdown block for ``benchmarks/results/NAME``."""
    table = RESULTS / f"{name}.md"
    if not table.exists():
        raise PluginError(f"results marker names benchmarks/results/{name}.md, which does not exist")
    meta_path = RESULTS / f"{name}.json"
    meta: dict[str, Any] = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    machine = meta.get("machine", {})
    command = meta.get("command") or _command_from_index(name) or "(command not recorded)"
    date = machine.get("date", "(date not recorded)")
    cpus = machine.get("cpus_available", machine.get("cpus", "?"))
    lines = [f"*Snapshot `benchmarks/results/{name}.json`: `{command}`, run {date} on {cpus} CPUs.*", ""]
    # the snapshot's own headings sit one level under the page's section
    body = re.sub(r"^(#+) ", lambda m: "#" * min(len(m.group(1)) + 1, 6) + " ", table.read_text(), flags=re.M)
    lines.append(body.strip())
    named = [Path(figure).name for figure in meta.get("figures", []) or []]
    kept = [png.name for png in sorted(RESULTS.glob(f"{name}*.png"))]  # a snapshot's own figures
    for png in dict.fromkeys(named + kept):
        if (RESULTS / png).exists():
            lines += ["", f"![{png}](results/{png})"]
    return "\n".join(lines) + "\n"


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    return MARKER.sub(lambda m: snapshot(m.group(1)), markdown)
