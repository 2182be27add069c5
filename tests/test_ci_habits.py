"""The project's CI habits (docs/DESIGN.md section 14): what `.ci/run` checks and how it fails,
the import contracts in `pyproject.toml`, and that the docs the code cites exist in the repo."""

from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parent.parent
CI_RUN = ROOT / ".ci" / "run"
DESIGN = ROOT / "docs" / "DESIGN.md"
CITING_DIRS = ("vpenv", "tests", "train", "policies")


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def _text_files(*dirs: str):
    for d in dirs:
        base = ROOT / d
        if base.is_file():
            yield base
            continue
        for path in sorted(base.rglob("*")):
            if path.suffix in (".py", ".md", ".txt", ".yml", ".yaml", ".toml", ".cfg") and path.is_file():
                yield path


# ------------------------------------------------------------------------------ pyproject.toml
def test_test_extra_installs_the_linters():
    test_extra = " ".join(_pyproject()["project"]["optional-dependencies"]["test"])
    assert re.search(r"\bruff\b", test_extra)
    assert re.search(r"\bimport-linter\b", test_extra)
    assert re.search(r"\bmypy\b", test_extra)


def test_mypy_is_configured():
    config = _pyproject()["tool"]["mypy"]
    assert config["python_version"] == "3.11" and config["files"] == ["vpenv"]
    # every ignore names its error code, and an ignore that is no longer needed is an error
    assert "ignore-without-code" in config["enable_error_code"] and config["warn_unused_ignores"]


def test_import_contracts_are_declared():
    config = _pyproject()["tool"]["importlinter"]
    assert config["root_package"] == "vpenv"
    contracts = config["contracts"]
    layers = [c for c in contracts if c["type"] == "layers"]
    assert len(layers) == 1
    flat = [part.strip(" ()") for layer in layers[0]["layers"] for part in re.split(r"[|:]", layer)]
    order = ["vpenv.cli", "vpenv.training", "vpenv.policies", "vpenv.envs", "vpenv.maps"]
    order += ["vpenv.perception", "vpenv.grasp", "vpenv.sim", "vpenv.geometry", "vpenv.execution"]
    positions = [flat.index(name) for name in order]
    assert positions == sorted(positions), "layers out of the documented order (docs/ARCHITECTURE.md)"
    assert "vpenv.execution" in layers[0]["layers"], "the execution engine is a layer of its own"
    forbidden = {c["name"]: c for c in contracts if c["type"] == "forbidden"}
    env = forbidden["the env knows no policy"]
    assert env["source_modules"] == ["vpenv.envs"] and env["forbidden_modules"] == ["vpenv.policies"]
    detector = forbidden["the detector knows no env"]
    assert detector["source_modules"] == ["vpenv.grasp"]
    assert set(detector["forbidden_modules"]) == {"vpenv.envs", "vpenv.maps", "vpenv.perception", "vpenv.sim"}
    cli = forbidden["library code knows no CLI"]
    assert set(cli["forbidden_modules"]) == {"vpenv.commands", "vpenv.cli"}
    assert not {"vpenv.cli", "vpenv.commands", "vpenv.bench"} & set(cli["source_modules"])
    acyclic = [c for c in contracts if c["type"] == "acyclic_siblings"]
    assert len(acyclic) == 1 and "vpenv.experiments" in acyclic[0]["ancestors"]


# ------------------------------------------------------------------------------ .ci/run
def test_ci_runs_the_readme_command_and_the_linters():
    lines = [line.strip() for line in CI_RUN.read_text(encoding="utf-8").splitlines()]
    assert "python -m pytest" in lines  # the README's test command, exactly
    script = "\n".join(lines)
    for check in ("ruff check .", "ruff format --check .", "lint-imports", "mypy vpenv"):
        assert check in script
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert 'pip install -e ".[test]" && python -m pytest' in readme


def _checks_part() -> str:
    """The part of .ci/run after the installs (the installs need the network)."""
    text = CI_RUN.read_text(encoding="utf-8")
    start = text.index("failed=()")
    return "set -euo pipefail\n" + text[start:]


def _stub(directory: Path, name: str, body: str) -> None:
    path = directory / name
    path.write_text("#!/usr/bin/env bash\n" + body + "\n", encoding="utf-8")
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)


def _run_checks(
    tmp_path: Path, pytest_rc: int = 0, ruff_rc: int = 0, format_rc: int = 0, lint_rc: int = 0, mypy_rc: int = 0
):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "calls.log"
    _stub(bin_dir, "python", f'echo "python $*" >> {log}; exit {pytest_rc}')
    _stub(
        bin_dir,
        "ruff",
        f'echo "ruff $*" >> {log}; if [ "$1" = format ]; then exit {format_rc}; fi; exit {ruff_rc}',
    )
    _stub(bin_dir, "lint-imports", f'echo "lint-imports $*" >> {log}; exit {lint_rc}')
    _stub(bin_dir, "mypy", f'echo "mypy $*" >> {log}; exit {mypy_rc}')
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run(
        ["bash", "-c", _checks_part()], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
    )
    calls = log.read_text(encoding="utf-8").splitlines() if log.exists() else []
    return proc, calls


def test_ci_checks_pass_when_all_pass(tmp_path):
    proc, calls = _run_checks(tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert calls == ["python -m pytest", "ruff check .", "ruff format --check .", "lint-imports ", "mypy vpenv"]


@pytest.mark.parametrize(
    "failing",
    [
        {"pytest_rc": 1},
        {"pytest_rc": 2},
        {"pytest_rc": 5},  # no tests collected: a failure, never a pass
        {"ruff_rc": 1},
        {"format_rc": 1},
        {"lint_rc": 1},
        {"mypy_rc": 1},
    ],
)
def test_ci_checks_fail_when_any_fails(tmp_path, failing):
    proc, calls = _run_checks(tmp_path, **failing)
    assert proc.returncode != 0
    assert len(calls) == 5, "every check runs, so one CI run reports all failures"
    if failing.get("pytest_rc") == 5:
        assert "no tests" in proc.stderr


# ------------------------------------------------------------------------------ docs
def test_cited_design_sections_exist():
    headings = set(re.findall(r"^##+ (\d+[a-z]?(?:\.\d+)?)\.? ", DESIGN.read_text(encoding="utf-8"), re.M))
    cite = re.compile(r"docs/DESIGN\.md,? sections? ((?:\d+[a-z]?(?:\.\d+)?(?:, | and )?)+)")
    cited: dict[str, list[str]] = {}
    for path in _text_files(*CITING_DIRS):
        for match in cite.finditer(path.read_text(encoding="utf-8", errors="replace")):
            for number in filter(None, (n.strip() for n in re.split(r", | and ", match.group(1)))):
                cited.setdefault(number, []).append(str(path.relative_to(ROOT)))
    assert cited, "no docs/DESIGN.md citations found"
    missing = {n: files for n, files in cited.items() if n not in headings}
    assert not missing, f"cited sections missing from docs/DESIGN.md: {missing}"


def test_design_keeps_the_section_numbers():
    headings = re.findall(r"^## (\d+[a-z]?)\. ", DESIGN.read_text(encoding="utf-8"), re.M)
    numbered = [h for h in headings if h.isdigit()]
    assert numbered == [str(i) for i in range(1, len(numbered) + 1)]  # in order, none renumbered away
    assert len(numbered) >= 15
    assert "8b" in headings


def test_policies_readme_points_at_a_design_section():
    assert re.search(r"^## \S+ Policies$", DESIGN.read_text(encoding="utf-8"), re.M)


#: A path into the team folder beside the repository (the pattern is assembled from pieces so
#: that this file does not match it).
OUTSIDE = re.compile("shared" + "/|" + re.escape("..") + "/" + "shared")


@pytest.mark.parametrize(
    "directory",
    [
        "vpenv",
        "tests",
        "train",
        "policies",
        "docs",
        "README.md",
    ],
)
def test_nothing_refers_outside_the_repository(directory):
    hits = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in _text_files(directory)
        for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
        if OUTSIDE.search(line)
    ]
    assert not hits, f"references outside the repository: {hits}"
