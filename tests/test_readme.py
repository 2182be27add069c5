"""The README stays a newcomer's page and says only what is true: short, every registered env id
in it, every ``vpenv`` command it names a real one (its full commands parse), and every page it
links to present."""

from __future__ import annotations

import argparse
import pathlib
import re
import shlex

import gymnasium as gym
import pytest

import vpenv  # noqa: F401  (registers the envs)
from vpenv.cli import build_parser

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
USAGE = (ROOT / "docs" / "usage.md").read_text(encoding="utf-8")  # where the README sends users for the rest
MAX_LINES = 150


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """A parser's subcommands (name -> parser); empty when it has none."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _code() -> list[str]:
    """The README's inline code spans and the lines of its code blocks."""
    blocks = re.findall(r"```[a-z]*\n(.*?)```", README, flags=re.S)
    prose = re.sub(r"```[a-z]*\n.*?```", "", README, flags=re.S)
    lines = [line for block in blocks for line in block.splitlines()]
    return lines + re.findall(r"`([^`\n]+)`", prose)


def _full_commands(text: str = README) -> list[str]:
    """Every ``vpenv ...`` command of a page's shell blocks (one per ``&&`` part)."""
    commands = []
    for block in re.findall(r"```(?:bash|sh)\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            commands += [part.strip() for part in line.split("&&") if part.strip().startswith("vpenv ")]
    return commands


def test_the_readme_is_short():
    assert len(README.splitlines()) <= MAX_LINES


def test_every_registered_env_id_is_in_the_readme():
    ids = sorted(env_id for env_id in gym.envs.registry if env_id.startswith("ViewpointGrasp"))
    assert len(ids) >= 8
    missing = [env_id for env_id in ids if f"`{env_id}`" not in README]
    assert not missing, f"README does not list {missing}"


def test_every_vpenv_command_the_readme_names_exists():
    top = _subcommands(build_parser())
    named = []
    for span in _code():
        for match in re.finditer(r"(?:^|[\s(])vpenv ([a-z][a-z0-9-]*)(?: ([a-z][a-z0-9-]*))?", span):
            command, action = match.groups()
            named.append(command)
            assert command in top, f"`vpenv {command}` is not a vpenv command ({', '.join(top)})"
            actions = _subcommands(top[command])
            if actions and action is not None:
                assert action in actions, f"`vpenv {command} {action}`: {command} has {', '.join(actions)}"
    assert {"evaluate", "experiment", "replay", "train-policy"} <= set(named)


@pytest.mark.parametrize("command", _full_commands() + _full_commands(USAGE))
def test_the_readme_and_usage_commands_parse(command):
    parser = build_parser()
    try:
        args = parser.parse_args(shlex.split(command)[1:])
    except SystemExit as exc:  # argparse's way of refusing a command line
        raise AssertionError(f"vpenv refuses the documented command: {command}") from exc
    assert hasattr(args, "_run")


def test_the_main_job_is_a_command_of_the_readme():
    assert any(
        c.startswith("vpenv evaluate ") and "--policies random,head-on,smart,oracle" in c for c in _full_commands()
    )


def test_the_pages_the_readme_links_exist():
    links = re.findall(r"\]\(([^)#]+)\)", README) + re.findall(r"`(docs/[^`\s]+\.md)`", README)
    assert links
    missing = [link for link in links if not (ROOT / link).exists()]
    assert not missing, f"README links to missing pages: {missing}"


ARCHITECTURE = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")


def _modules() -> list[pathlib.Path]:
    """The package's public modules and subpackages (no ``_private``, ``__init__``, assets or configs)."""
    package = ROOT / "vpenv"
    found = []
    for path in sorted(package.rglob("*")):
        parts = path.relative_to(package).parts
        if any(part.startswith(("_", ".")) or part in ("assets", "configs") for part in parts):
            continue
        if (path.suffix == ".py") or (path.is_dir() and (path / "__init__.py").exists()):
            found.append(path.relative_to(ROOT))
    return found


def test_the_architecture_map_names_every_module():
    missing = []
    for path in _modules():
        if len(path.parts) == 2:  # vpenv/x.py or vpenv/x: by its path
            shown = f"vpenv/{path.stem}" in ARCHITECTURE or f"vpenv.{path.stem}" in ARCHITECTURE
        else:  # a submodule: by its name (a command's or benchmark's also by its hyphenated name)
            names = {path.stem, path.stem.replace("_", "-")}
            shown = any(re.search(rf"\b{re.escape(name)}\b", ARCHITECTURE) for name in names)
        if not shown:
            missing.append(str(path))
    assert not missing, f"docs/ARCHITECTURE.md does not map {missing}"


def test_the_architecture_layers_are_the_import_contracts():
    import tomllib

    layers = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["importlinter"]
    contract = next(c for c in layers["contracts"] if c["type"] == "layers")
    declared = {name.strip("() ") for layer in contract["layers"] for name in re.split(r"[|:]", layer)}
    block = ARCHITECTURE.split("## Import layers", 1)[1].split("```")[1]
    shown = set(re.findall(r"vpenv\.[a-z_]+", block))
    assert declared == shown, f"declared only: {declared - shown}; drawn only: {shown - declared}"


def test_the_architecture_lists_every_benchmark():
    bench = ROOT / "vpenv" / "bench"
    names = [re.search(r'^NAME = "([^"]+)"', p.read_text(encoding="utf-8"), re.M) for p in bench.glob("[a-z]*.py")]
    missing = [m.group(1) for m in names if m and f"`{m.group(1)}`" not in ARCHITECTURE]
    assert not missing, f"docs/ARCHITECTURE.md does not list the benchmarks {missing}"
