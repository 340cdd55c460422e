"""The README and docs/ say what the product does: their runnable blocks run, and print the figures they name.

A block fenced as ```` ```bash runnable ```` runs as it stands (bash, in a scratch folder, with
this Python's ``pushlab`` first on the PATH); ```` ```bash runnable server ```` runs against a
``pushlab serve`` the test starts, its ``localhost:8000`` rewritten to that server. The line
``<!-- expect: A; B -->`` under a block lists what its output must contain, each part as written.
Links between the pages must point at files that exist.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from support import REPO, start_server, stop

PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
BLOCK = re.compile(r"```bash runnable( server)?\n(.*?)```\n<!-- expect: (.*?) -->", re.S)
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    server: bool
    script: str
    expect: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.page.relative_to(REPO)}:{self.line}"


def blocks() -> list[Block]:
    out = []
    for page in PAGES:
        text = page.read_text()
        for m in BLOCK.finditer(text):
            out.append(Block(page, text[: m.start()].count("\n") + 1, bool(m.group(1)), m.group(2),
                             tuple(e.strip() for e in m.group(3).split(";") if e.strip())))
    return out


def run(block: Block, tmp_path: Path, base: str | None = None) -> str:
    script = block.script
    if base is not None:
        script = script.replace("localhost:8000", base).replace("http://127.0.0.1:8000", base)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    out = subprocess.run(["bash", "-euo", "pipefail", "-c", script], capture_output=True, text=True, timeout=600,
                         cwd=tmp_path, env=env)
    assert out.returncode == 0, f"{block}: exit {out.returncode}\n{out.stdout}\n{out.stderr}"
    written = "".join(p.read_text() for p in sorted(tmp_path.glob("*.json")))
    return out.stdout + written


def test_the_pages_have_runnable_blocks_with_figures():
    found = blocks()
    assert {b.page.name for b in found} >= {"README.md", "commands.md"}
    assert all(b.expect for b in found)
    unmarked = [f"{p.relative_to(REPO)}" for p in PAGES for m in re.finditer(r"```bash runnable", p.read_text())]
    assert len(unmarked) == len(found), "a runnable block without its <!-- expect: --> line"


@pytest.mark.parametrize("block", [b for b in blocks() if not b.server], ids=str)
def test_a_runnable_block_prints_its_figures(block, tmp_path):
    output = run(block, tmp_path)
    missing = [e for e in block.expect if e not in output]
    assert missing == [], f"{block}: {missing} not in\n{output}"


@pytest.mark.parametrize("block", [b for b in blocks() if b.server], ids=str)
def test_a_runnable_block_against_the_server_prints_its_figures(block, tmp_path):
    proc, base = start_server(tmp_path / "data")
    try:
        output = run(block, tmp_path, base=base)
    finally:
        stop(proc)
    missing = [e for e in block.expect if e not in output]
    assert missing == [], f"{block}: {missing} not in\n{output}"


def test_links_between_the_pages_point_at_files():
    broken = []
    for page in PAGES:
        for target in LINK.findall(page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(REPO)} -> {target}")
    assert broken == []


def test_the_readme_is_a_front_door():
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    assert "pushlab serve" in text and "python -m pytest" in text
    assert "../shared" not in text  # models come from MuJoCo Menagerie; ../shared is the tests'
