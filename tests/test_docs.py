"""The docs: generated parts in step with the code, references that resolve, the citation file,
the type marker, and the docs site's strict build."""

import dataclasses
import importlib.util
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import uavnav
from uavnav.cli import config_docs as docs
from uavnav.config import AGENT_NAMES, AgentConfig, Sb3Config
from uavnav.env.config import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


@pytest.mark.parametrize("page", sorted(docs.PAGES))
def test_generated_part_matches_the_code(page):
    """Fails when a config field, default or docstring changed without
    `python -m uavnav.cli.config_docs`."""
    text = (DOCS / page).read_text(encoding="utf-8")
    assert docs.with_generated(text, docs.PAGES[page]()) == text, (
        f"docs/{page} is out of date: run `python -m uavnav.cli.config_docs` "
        "from the repository root"
    )


def test_check_mode_reports_a_stale_page(tmp_path):
    for page in docs.PAGES:
        text = (DOCS / page).read_text(encoding="utf-8")
        (tmp_path / page).write_text(text, encoding="utf-8")
    assert docs.main(["--docs", str(tmp_path), "--check"]) == 0
    stale = tmp_path / "agents.md"
    stale.write_text(docs.with_generated(stale.read_text(), "| old |"), encoding="utf-8")
    assert docs.main(["--docs", str(tmp_path), "--check"]) == 1
    assert docs.main(["--docs", str(tmp_path)]) == 0  # rewrites it
    assert docs.main(["--docs", str(tmp_path), "--check"]) == 0
    assert stale.read_text() == (DOCS / "agents.md").read_text()


@pytest.mark.parametrize("cls", [EnvConfig, AgentConfig, Sb3Config])
def test_every_field_has_a_docstring(cls):
    described = docs.field_docs(cls)
    assert list(described) == [f.name for f in dataclasses.fields(cls)]
    assert all(described.values()), [name for name, text in described.items() if not text]


def test_agents_table_shows_each_agent_and_what_sb3_does_not_read():
    table = docs.agents_table()
    header = table.splitlines()[0]
    assert header == "| field | " + " | ".join(f"`{a}`" for a in AGENT_NAMES) + " |"
    rows = {line.split(" | ")[0].strip("| `"): line for line in table.splitlines()[2:]}
    assert len(rows) == len(dataclasses.fields(AgentConfig)) - 1  # all but `name`
    # dqn: an MLP (bold: not AgentConfig's default); sb3_ppo does not read `network`
    assert rows["network"] == (
        "| `network` | **`mlp`** | **`mlp`** | **`noisy`** | `improved` | – | – | – |"
    )
    assert rows["lr"].endswith("| `0.0003` | **`0.0001`** | **`5e-5`** |")


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (True, "true"),
        (50_000, "50_000"),
        (1000, "1000"),
        (5e-5, "5e-5"),
        (0.0003, "0.0003"),
        (None, "None"),
        ((0.5, 0.5), "[0.5, 0.5]"),
        ("mlp", "mlp"),
    ],
)
def test_values_are_written_as_in_toml(value, text):
    assert docs.value(value) == text


def test_references_become_links():
    text = 'the rule (docs/environment.md, "Layout rules"; docs/decisions.md) | x'
    assert docs.linked(text, "environment.md") == (
        "the rule ([Layout rules](#layout-rules); [decisions.md](decisions.md)) \\| x"
    )
    assert docs.linked(text, "agents.md").startswith(
        "the rule ([environment.md, Layout rules](environment.md#layout-rules);"
    )


def test_environment_page_states_what_the_code_does():
    """The hand-written numbers of docs/environment.md, checked against the code."""
    import gymnasium as gym

    from uavnav.env.layouts import PAPER_LAYOUT
    from uavnav.env.render import ascii_map

    text = (DOCS / "environment.md").read_text(encoding="utf-8")
    layout = ascii_map(15, PAPER_LAYOUT, [], (0, 0), (14, 14))
    assert f"```\n{layout}```" in text  # the map of "The fixed layout"
    assert len(PAPER_LAYOUT) == 41 and "41 cells" in text
    nu = ", ".join(f"{w:.2f}" for w in EnvConfig().reward_weights)
    assert f"nu = ({nu})" in text
    defaults = EnvConfig()
    for claim in (
        f"r_goal = {defaults.r_goal:g}",
        f"r_collision = {defaults.r_collision:g}",
        f"`r_progress = {defaults.r_progress:g}` and `step_cost = {defaults.step_cost:g}`",
        f"`sigma_min = {defaults.sigma_min:g}`",
    ):
        assert claim in text, claim
    paper = gym.make("uavnav/UAVNav-v0").observation_space.shape[0]
    grid = gym.make("uavnav/UAVNav-grid-v0").observation_space.shape[0]
    assert f"= {paper}` by default" in text and f"`A*A + 3 = {grid}`" in text
    rows = {line.split(" | ")[0].strip("| `"): line for line in text.splitlines()}
    for env_id, kwargs in uavnav.ENV_IDS.items():  # the "Versions" table
        for key, value in kwargs.items():
            setting = f'"{value}"' if isinstance(value, str) else f"{value:g}"
            assert f"`{key} = {setting}`" in rows[env_id], env_id


# ----------------------------------------------------------------------------- references
#: a reference in the code: README.md or docs/<page>.md, optionally with , "Section"
REFERENCE = re.compile(r'(?<![\w/])(README\.md|docs/[\w./-]+\.md)(?:,\s*(?:#:?\s*)?"([^"]+)")?')


def headings(page: Path) -> set[str]:
    """The anchors of a markdown page's headings (lines starting with #, outside fences)."""
    anchors, fenced = set(), False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and re.match(r"#{1,6} ", line):
            anchors.add(docs.slug(line.lstrip("#").strip()))
    return anchors


def code_files():
    for folder in (ROOT / "src" / "uavnav", ROOT / "bench"):
        yield from sorted(folder.rglob("*.py"))
        yield from sorted(folder.rglob("*.toml"))


def test_references_in_the_code_resolve():
    """Every ``docs/<page>.md, "Section"`` or ``README.md, "Section"`` cited in the code names an
    existing page and one of its headings."""
    broken = []
    for path in code_files():
        for match in REFERENCE.finditer(path.read_text(encoding="utf-8")):
            page = ROOT / match.group(1)
            where = f"{path.relative_to(ROOT)}: {match.group(0)!r}"
            if not page.is_file():
                broken.append(f"{where}: no such page")
            elif match.group(2) and docs.slug(" ".join(match.group(2).split())) not in headings(
                page
            ):
                broken.append(f"{where}: no such heading")
    assert not broken, "\n".join(broken)


def test_the_code_cites_no_spec():
    """The code cites the user documentation only, never a design document users do not have."""
    cited = [
        f"{path.relative_to(ROOT)}:{i}"
        for path in code_files()
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1)
        if re.search(r"\bSPEC\b", line)
    ]
    assert not cited, cited


# ----------------------------------------------------------------------------- packaging
def test_citation_file():
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0"
    assert cff["version"] == uavnav.__version__
    assert cff["license"] == "MIT"
    paper = cff["preferred-citation"]
    assert paper["title"] == "UAV Trajectory Optimization via Improved Noisy Deep Q-Network"
    assert paper["year"] == 2026
    assert [a["family-names"] for a in paper["authors"]] == [
        "Zhang",
        "Cheraghy",
        "Liu",
        "Farhadi",
        "Soltanpour",
        "Zhong",
    ]
    assert "arXiv:2602.05644" in [i["value"] for i in paper["identifiers"]]


def test_py_typed_ships():
    assert (ROOT / "src" / "uavnav" / "py.typed").is_file()
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert "py.typed" in pyproject["tool"]["setuptools"]["package-data"]["uavnav"]


@pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("material") is None,
    reason="mkdocs-material is not installed (pip install -e '.[dev]')",
)
def test_docs_site_builds_strictly(tmp_path):
    """``mkdocs build --strict``: a broken link, an unknown anchor or a missing nav page fails."""
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert (tmp_path / "environment" / "index.html").is_file()
    assert (tmp_path / "agents" / "index.html").is_file()


def test_the_readme_results_section_is_at_most_40_lines():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    start = lines.index("## Results") + 1
    end = next(i for i in range(start, len(lines)) if lines[i].startswith("## "))
    assert end - start <= 40, f"README's Results section is {end - start} lines (at most 40)"
