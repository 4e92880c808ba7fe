"""``uavnav config show``: every field of a resolved config with its value and its doc line, as
a TOML file that ``--config`` reads back.

The doc lines are the attribute docstrings of the config dataclasses (the string under each
field in :mod:`uavnav.config` and :mod:`uavnav.env.config`), read by
:func:`uavnav.config.field_docs` as for the docs' tables (:mod:`uavnav.cli.config_docs`), so
they are written in one place only.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import textwrap

from uavnav import config as C
from uavnav.cli.common import Parser, agent_option, config_options, run_config

WIDTH = 100


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """``uavnav config show``."""
    p = subparsers.add_parser(
        "config",
        help="show an agent's resolved config: every field, its value and what it is",
        description="Inspect configs.",
    )
    config_sub = p.add_subparsers(
        dest="config_command", required=True, parser_class=Parser, metavar="ACTION"
    )
    p = config_sub.add_parser(
        "show",
        help="every field of every section, its value and its doc line, as TOML",
        description=cmd_config_show.__doc__,
    )
    agent_option(p)
    config_options(p)
    p.set_defaults(func=cmd_config_show)


def cmd_config_show(args: argparse.Namespace) -> int:
    """Print an agent's resolved config (defaults, then --config, then --set): every field of
    every section with its value and, above it, what it is; the output is a TOML file that
    --config reads back."""
    print(show(run_config(args, agent=args.agent)), end="")
    return 0


def show(config: C.RunConfig) -> str:
    """The sections of ``config`` (``RunConfig.to_dict``: ``[sb3]`` only for an SB3 agent),
    each field preceded by its doc as ``#`` lines; a field an SB3 baseline does not read is
    marked so."""
    name = config.agent.name
    lines = [
        f"# uavnav config show: every field of the {name} config, its value and what it is",
        "",
    ]
    for section, values in config.to_dict().items():
        cls = C.SECTIONS[section]
        summary = (inspect.getdoc(cls) or "").split("\n\n")[0]
        lines += _comment(" ".join(summary.split()))
        lines.append(f"[{section}]")
        docs = C.field_docs(cls)
        for f in dataclasses.fields(cls):
            doc = docs.get(f.name, "")
            if section == "agent" and C.is_sb3(name) and f.name not in C.SB3_READS[name]:
                doc = f"(not read by {name}: keep the default) {doc}"
            lines += _comment(doc)
            if values[f.name] is None:  # TOML has no null
                lines.append(f"# {f.name} is unset (None: the default)")
            else:
                lines.append(f"{f.name} = {C.toml_value(values[f.name])}")
        lines.append("")
    return "\n".join(lines)


def _comment(text: str) -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent="# ", subsequent_indent="# ") if text else []
