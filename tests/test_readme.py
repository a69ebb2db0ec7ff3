"""The code blocks of README.md and docs/**/*.md run as written, so the documentation cannot rot.

The convention (docs/architecture.md, "Documentation"):

* Every ```` ```python ```` block runs. The blocks of one page run top to bottom in one namespace, in a fresh
  temporary working directory, with ``morse.train`` capped at one epoch (``total_steps=1``): a page shows
  the budget a user would run, the test checks that the code runs.
* Every ``morse ...`` command of a ```` ```bash ```` block is parsed by the command line's own argument
  parser (commands, flags and choices are checked; nothing is run).
* ``<!-- docs-test: skip (reason) -->`` on the line before a fence exempts that block. Keep it rare: a
  skipped block is one that can rot.
* Blocks in other languages (``text``, ``yaml``) are not checked.

Also checked here: every ``TrainConfig`` / ``PPOConfig`` / ``ReinforceConfig`` field is documented in
docs/configuration.md with its actual default, every committed report ``results/**/*.md`` is included
by a docs page, and the README stays a README (<= 200 lines, the quick start in its first 40).
"""

from __future__ import annotations

import ast
import dataclasses
import re
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

import morse
from morse.tasks import registry

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]
SKIP = "<!-- docs-test: skip"
FENCE = re.compile(r"^```(\w*)")


@dataclass
class Block:
    page: Path
    line: int  # 1-based line of the first code line
    lang: str
    code: str
    skip: bool


def blocks(page: Path) -> list[Block]:
    """The fenced code blocks of ``page`` (fences at column 0)."""
    lines = page.read_text().splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        j = i + 1
        while j < len(lines) and not lines[j].startswith("```"):
            j += 1
        prev = lines[i - 1].strip() if i > 0 else ""
        out.append(Block(page, i + 2, m.group(1), "\n".join(lines[i + 1 : j]), prev.startswith(SKIP)))
        i = j + 1
    return out


def _rel(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


def _pages_with(lang: str) -> list[Path]:
    return [p for p in PAGES if any(b.lang == lang and not b.skip for b in blocks(p))]


def run_page(page: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """Run the page's python blocks in order in one namespace (``morse.train`` capped at one epoch)."""
    real_train = morse.train

    def one_epoch_train(*args: Any, **kwargs: Any) -> Any:
        kwargs["total_steps"] = 1
        return real_train(*args, **kwargs)

    monkeypatch.setattr(morse, "train", one_epoch_train)
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # pages may register tasks
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, Any] = {"__name__": "__docs__"}
    for b in blocks(page):
        if b.lang == "python" and not b.skip:
            code = "\n" * (b.line - 1) + b.code  # tracebacks point at the page's own lines
            exec(compile(code, _rel(page), "exec"), namespace)
    return namespace


def test_readme_task_example_runs(tmp_path, monkeypatch):
    ns = run_page(ROOT / "README.md", tmp_path, monkeypatch)
    result = ns["result"]
    assert set(result.weights) == {"task", "forward", "ctrl", "alive"}
    assert 0.0 <= result.success_rate <= 1.0


@pytest.mark.parametrize("page", [p for p in _pages_with("python") if p != ROOT / "README.md"], ids=_rel)
def test_docs_python_blocks_run(page, tmp_path, monkeypatch):
    run_page(page, tmp_path, monkeypatch)


def _commands(code: str) -> list[str]:
    """The ``morse ...`` command lines of a shell block (continuation lines joined)."""
    joined = re.sub(r"\\\n\s*", " ", code)
    return [ln.strip() for ln in joined.splitlines() if ln.strip().startswith("morse ")]


@pytest.mark.parametrize("page", _pages_with("bash"), ids=_rel)
def test_docs_cli_commands_parse(page, capsys):
    from morse.cli import build_parser

    parser = build_parser()
    for b in blocks(page):
        if b.lang != "bash" or b.skip:
            continue
        for cmd in _commands(b.code):
            try:
                parser.parse_args(shlex.split(cmd, comments=True)[1:])
            except SystemExit:
                err = capsys.readouterr().err.strip().splitlines()[-1:]
                pytest.fail(f"{_rel(page)}:{b.line}: the CLI refuses {cmd!r}: {err}")


def _documented_defaults(section: str) -> dict[str, str]:
    """``{key: default cell}`` of the tables ``| `key` | `default` | ... |`` in ``section``."""
    return dict(re.findall(r"^\| `([a-z_0-9]+)` \| `([^`]*)` \|", section, re.M))


def _same(doc: str, value: Any) -> bool:
    try:
        parsed = ast.literal_eval(doc)
    except (ValueError, SyntaxError):
        parsed = doc  # a bare string default such as fisher
    return parsed == value


def test_configuration_page_documents_every_field():
    from morse.inner.ppo import PPOConfig
    from morse.inner.reinforce import ReinforceConfig
    from morse.trainer.config import TrainConfig

    text = (DOCS / "configuration.md").read_text()
    parts = re.split(r"^## `(\w+)`$", text, flags=re.M)
    sections = dict(zip(parts[1::2], parts[2::2], strict=True))
    problems = []
    for cls in (TrainConfig, PPOConfig, ReinforceConfig):
        documented = _documented_defaults(sections.get(cls.__name__, ""))
        for f in dataclasses.fields(cls):
            default = f.default_factory() if f.default is dataclasses.MISSING else f.default
            if f.name not in documented:
                problems.append(f"{cls.__name__}.{f.name} (default {default!r}) is not documented")
            elif not _same(documented[f.name], default):
                problems.append(f"{cls.__name__}.{f.name}: documented {documented[f.name]}, is {default!r}")
        extra = set(documented) - {f.name for f in dataclasses.fields(cls)}
        problems += [f"{cls.__name__}: documented {k!r} is not a field" for k in sorted(extra)]
    assert not problems, "docs/configuration.md:\n" + "\n".join(problems)


def test_every_results_report_is_in_the_docs():
    included = set()
    for page in DOCS.rglob("*.md"):
        included |= set(re.findall(r'^--8<-- "([^"]+)"', page.read_text(), re.M))
    reports = {p.relative_to(ROOT).as_posix() for p in (ROOT / "results").rglob("*.md")}
    missing = sorted(reports - included)
    assert not missing, f"results reports not included by any docs/results/files/*.md page: {missing}"


def test_readme_is_short_with_the_quick_start_on_top():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines; the details belong in docs/"
    head = "\n".join(lines[:40])
    assert "make demo" in head and "make test" in head
