"""The command line answers at once: ``import morse`` and ``morse ... --help`` load no heavy library.

Behavioural checks (which modules a fresh interpreter has loaded), not wall-clock ones: each case runs in a
subprocess, since this test process has long imported torch.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import morse
import morse.cli

HEAVY = ("torch", "numpy", "gymnasium", "mujoco", "matplotlib", "scipy", "optuna")


def heavy_modules_after(code: str) -> list[str]:
    """The :data:`HEAVY` modules loaded once a fresh interpreter has run ``code``."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_morse_and_building_the_parser_load_nothing_heavy():
    assert heavy_modules_after("import morse, morse.cli\nmorse.cli.build_parser()") == []


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["plot", "--help"],
        ["export", "--help"],
        ["experiment", "--help"],
        ["bench", "--help"],
        ["train", "--help"],
    ],
    ids=" ".join,
)
def test_help_loads_nothing_heavy(argv):
    code = f"import morse.cli\ntry:\n    morse.cli.main({argv!r})\nexcept SystemExit:\n    pass"
    assert heavy_modules_after(code) == []


def test_a_subcommand_module_is_imported_when_that_subcommand_is_parsed():
    code = (
        "import sys, morse.cli\nmorse.cli.build_parser().parse_args(['plot', 'runs/x'])\n"
        "mods = ('morse.trainer.plot', 'morse.trainer.cli', 'morse.benchmarks.compare')\n"
        "print([m in sys.modules for m in mods])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[True, False, False]"


def test_a_command_whose_module_is_absent_is_left_out(monkeypatch, capsys):
    monkeypatch.setattr(morse.cli, "_COMMANDS", [*morse.cli._COMMANDS, ("ghost", None, "morse.ghost", "-")])
    with pytest.raises(SystemExit):
        morse.cli.build_parser().parse_args(["ghost"])
    assert "invalid choice: 'ghost'" in capsys.readouterr().err


def test_the_public_names_resolve_on_first_use():
    import morse.tasks
    import morse.trainer.api

    assert {name: getattr(morse, name) for name in morse.__all__}  # every public name resolves
    assert morse.train is morse.trainer.api.train and morse.Task is morse.tasks.Task
    assert set(morse.__all__) <= set(dir(morse))
    with pytest.raises(AttributeError, match="module 'morse' has no attribute 'nope'"):
        morse.nope  # noqa: B018
