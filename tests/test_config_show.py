"""uavnav config show: every field of every section of an agent's config, with its value and
its doc line, as TOML that --config reads back (uavnav.cli.config)."""

import dataclasses
import tomllib

import pytest

from uavnav import config as C
from uavnav.cli import main
from uavnav.config import field_docs


@pytest.mark.parametrize("agent", C.AGENT_NAMES)
def test_it_names_every_field_with_its_value_and_doc(agent, capsys):
    assert main(["config", "show", "--agent", agent, "--set", "agent.hidden=64"]) == 0
    text = capsys.readouterr().out
    cfg = C.build({}, ["agent.hidden=64"], agent=agent)
    assert C.build(tomllib.loads(text)) == cfg  # the output is a config file of the same run
    lines = text.splitlines()
    sections = ["env", "agent", "train", *(["sb3"] if C.is_sb3(agent) else [])]
    assert [line for line in lines if line.startswith("[")] == [f"[{s}]" for s in sections]
    for section in sections:
        cls = C.SECTIONS[section]
        for f in dataclasses.fields(cls):
            doc = field_docs(cls)[f.name]
            assert any(
                line.startswith((f"{f.name} = ", f"# {f.name} is unset")) for line in lines
            ), f.name
            assert doc.split()[0] in text  # its doc line is shown
    assert "hidden = 64" in lines
    unread = "(not read by" in text
    assert unread == C.is_sb3(agent)


def test_every_agent_field_is_shown_for_the_default_agent(capsys):
    assert main(["config", "show"]) == 0
    lines = capsys.readouterr().out.splitlines()
    shown = {line.split(" = ")[0] for line in lines if " = " in line and not line.startswith("#")}
    assert {f.name for f in dataclasses.fields(C.AgentConfig)} <= shown
    assert 'name = "improved_noisy_dqn"' in lines


def test_a_bad_set_is_one_line(capsys):
    assert main(["config", "show", "--agent", "dqn", "--set", "agent.lrr=1"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'lr'" in err and len(err.strip().splitlines()) == 1
