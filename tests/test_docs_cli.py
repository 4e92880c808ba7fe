"""docs/cli.md is generated from the uavnav parser, and every option has a help string
(uavnav.cli.docs)."""

import argparse
import re
import sys
from pathlib import Path

import pytest

from uavnav.cli import build_parser
from uavnav.cli.docs import cli_markdown, commands, main

PAGE = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def test_docs_cli_md_is_what_the_parser_prints():
    text = PAGE.read_text(encoding="utf-8")
    recorded = re.search(r"argparse of Python (\d+)\.(\d+)", text)
    assert recorded, "docs/cli.md does not say which Python wrote it"
    if tuple(map(int, recorded.groups())) != sys.version_info[:2]:
        pytest.skip(f"docs/cli.md was written by Python {'.'.join(recorded.groups())}")
    assert text == cli_markdown(), "docs/cli.md is out of date: run python -m uavnav.cli.docs"


def test_every_command_and_option_has_a_help_string():
    missing = []
    for prog, parser in commands(build_parser()):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                missing += [f"{prog} {c.dest}" for c in action._choices_actions if not c.help]
            elif not action.help or action.help == argparse.SUPPRESS:
                missing.append(f"{prog} {'/'.join(action.option_strings) or action.dest}")
    assert not missing


def test_every_command_is_on_the_page():
    text = cli_markdown()
    for prog, _ in commands(build_parser()):
        assert f"\n## {prog}\n" in text
    assert "## uavnav config show" in text and "[Python API](api.md)" in text


def test_check_says_when_the_page_is_stale(tmp_path, capsys):
    page = tmp_path / "cli.md"
    page.write_text("old\n")
    assert main(["--out", str(page), "--check"]) == 1
    assert page.read_text() == "old\n" and "out of date" in capsys.readouterr().out
    assert main(["--out", str(page)]) == 0
    assert main(["--out", str(page), "--check"]) == 0
    assert page.read_text() == cli_markdown()
