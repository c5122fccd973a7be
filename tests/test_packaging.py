"""The package metadata (pyproject.toml) against the tree: every module is installed, the dependencies are
requirements.txt's, and a bench tool runs from outside the repository without path edits."""
import re
import subprocess
import sys
import tomllib
from helpers import ROOT

PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _name(requirement: str) -> str:
    return re.split(r"[\[<>=!~ ;]", requirement, maxsplit=1)[0].lower()


def test_every_top_level_module_and_package_is_declared():
    """A module added at the top level but not to `py-modules` would be left out of a non-editable install."""
    setuptools = PROJECT["tool"]["setuptools"]
    assert sorted(setuptools["py-modules"]) == sorted(p.stem for p in ROOT.glob("*.py"))
    folders = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"tests"}
    assert sorted(setuptools["packages"]) == sorted(folders)


def test_dependencies_are_the_pinned_requirements():
    """requirements.txt (what `make` installs) and pyproject.toml declare the same runtime set, torch pinned."""
    lines = [ln.split("#")[0].strip() for ln in (ROOT / "requirements.txt").read_text().splitlines()]
    required = {_name(ln): ln.replace(" ", "") for ln in lines if ln}
    declared = {_name(d): d.replace(" ", "") for d in PROJECT["project"]["dependencies"]}
    extras = PROJECT["project"]["optional-dependencies"]
    test_extra = {_name(d) for d in extras["test"]}
    ray_extra = {_name(d): d.replace(" ", "") for d in extras["ray"]}
    assert declared["torch"] == "torch==2.13.0"
    assert {n: s for n, s in required.items() if n not in test_extra | set(ray_extra)} == declared
    assert "pytest" in test_extra and "hypothesis" in test_extra
    # the [ray] extra is installed for the tests too, pinned alike
    assert ray_extra == {"ray": "ray==2.60.0"} and required["ray"] == ray_extra["ray"]


def test_a_bench_tool_runs_from_another_directory(tmp_path):
    """bench/ reaches the code through the installed package (`pip install -e .`), not sys.path edits."""
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "search_cost.py"), "--help"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "--training-logs" in r.stdout
    edit = "sys.path." + "insert("
    offenders = [p.relative_to(ROOT).as_posix() for p in ROOT.glob("**/*.py")
                 if ".venv" not in p.parts and edit in p.read_text()]
    assert offenders == []
