"""The docs follow the code: the campaign graph in docs/ARCHITECTURE.md is the one
``cefsim graph`` prints, the page stays short, every ADR has a status and an index
entry, and the API reference (pdoc, ``make docs``) builds without a warning."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cefsim import cli, steps
from cefsim.cli import main as cefsim_main

ROOT = Path(__file__).resolve().parents[2]
ARCHITECTURE = ROOT / "docs" / "ARCHITECTURE.md"
ADR = ROOT / "docs" / "adr"
MAX_ARCHITECTURE_LINES = 250
BEGIN, END = "<!-- graph:begin -->", "<!-- graph:end -->"


def _committed_diagram() -> str:
    text = ARCHITECTURE.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1, "one graph block between the markers"
    block = text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n")
    fence = re.fullmatch(r"```mermaid\n(.*?)```", block, re.S)
    assert fence, "the graph block is one ```mermaid fence"
    return fence.group(1)


def test_architecture_embeds_the_generated_graph(capsys):
    assert cefsim_main(["graph", "--format", "mermaid"]) == 0
    printed = capsys.readouterr().out
    assert printed == cli.graph_text("mermaid")
    assert _committed_diagram() == printed, (
        "docs/ARCHITECTURE.md's graph differs from `cefsim graph --format mermaid`: paste its output "
        f"between {BEGIN} and {END}")


def test_graph_has_every_step_and_transition_in_both_formats():
    for fmt, arrow in (("mermaid", "-->"), ("dot", "->")):
        text = cli.graph_text(fmt)
        assert text == cli.graph_text(fmt)  # deterministic
        edges = [line.strip().rstrip(";") for line in text.splitlines() if f" {arrow} " in line]
        assert edges == [f"{k.name} {arrow} {n}" for k in steps.STEPS for n in k.next]
        for kind in steps.STEPS:
            assert f"{kind.name}<br/>" in text or f'"{kind.name}\\n' in text, (fmt, kind.name)
            assert f"shard {kind.shard}" in text
    assert cefsim_main(["graph", "--format", "dot"]) == 0


def test_architecture_stays_short():
    lines = ARCHITECTURE.read_text().splitlines()
    assert len(lines) <= MAX_ARCHITECTURE_LINES, (
        f"docs/ARCHITECTURE.md has {len(lines)} lines (at most {MAX_ARCHITECTURE_LINES}): "
        "measurements and history go to docs/adr/ and bench/out/")


def test_every_adr_has_a_status_and_an_index_entry():
    index = (ADR / "README.md").read_text()
    records = sorted(ADR.glob("[0-9][0-9][0-9][0-9]-*.md"))
    assert records
    numbers = {p.name[:4] for p in records}
    assert len(numbers) == len(records), "one file per ADR number"
    for path in records:
        text = path.read_text()
        for heading in ("## Context", "## Decision", "## Status", "## Consequences"):
            assert heading in text, (path.name, heading)
        status = text.split("## Status", 1)[1].strip().splitlines()[0]
        match = re.fullmatch(r"(Accepted|Superseded by \[?(\d{4})\]?.*)", status)
        assert match, (path.name, status)
        if match.group(2):
            assert match.group(2) in numbers, (path.name, status)
        assert f"({path.name})" in index, f"docs/adr/README.md does not list {path.name}"


def test_no_link_points_at_a_section_of_decisions_md():
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        if "api" in path.relative_to(ROOT).parts:
            continue
        assert not re.search(r"DECISIONS\.md#", path.read_text()), path
    for link in re.findall(r"\]\(([^)#]+\.md)\)", ARCHITECTURE.read_text()):
        assert (ARCHITECTURE.parent / link).exists(), link


# pdoc imports every module of both packages; some services modules set up the embedded
# service on import (SQLite files under CEF_DATA_DIR, CEFSIM_ROBOT_DIR), so the build runs
# in a child process of its own, in a temporary directory, through pdoc's Python API.
BUILD = """
import json, pathlib, sys, warnings
import pdoc
out = pathlib.Path(sys.argv[1])
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    pdoc.pdoc("cefsim", "services", output_directory=out / "api")
(out / "warnings.json").write_text(json.dumps(
    [f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})" for w in caught]))
"""


@pytest.mark.slow
def test_api_reference_builds_without_warnings(tmp_path):
    env = {**os.environ, "CEF_DATA_DIR": str(tmp_path / "data"),
           "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    env.pop("CEFSIM_ROBOT_DIR", None)
    run = subprocess.run([sys.executable, "-c", BUILD, str(tmp_path)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-4000:]
    problems = json.loads((tmp_path / "warnings.json").read_text())
    assert not problems, "pdoc warned:\n" + "\n".join(problems)
    api = tmp_path / "api"
    assert (api / "cefsim" / "steps.html").exists() and (api / "services" / "worker" / "pipeline.html").exists()
