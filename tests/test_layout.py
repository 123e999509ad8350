"""The layering rules of pyproject.toml's [tool.importlinter], checked on every test run.

The linter's result is read from its exit code, one contract at a time (``--contract ID``),
never from its wording; and every contract is shown able to fail, on a copy of the tree with an
import added that breaks it.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("hmpcc", "world", "agents", "hmpcc_launch")

# contract id -> (a module added to the copy, its source): an import the contract forbids
BREAKERS = {
    "core-below-processes": ("hmpcc/model/intruder.py", "import world.metrics\n"),
    "robots-never-see-world": ("agents/intruder.py", "import world.sim\n"),
    "world-never-imports-robots": ("world/intruder.py", "import agents.cell\n"),
    "zenoh-in-few-modules": ("world/intruder.py", "import zenoh\n"),
    "msgpack-in-protocol": ("agents/intruder.py", "import msgpack\n"),
    "model-below-contract": ("hmpcc/model/intruder.py", "import hmpcc.contract.messages\n"),
    "view-reads-runs-and-contract": ("hmpcc_launch/view/intruder.py", "import world.sim\n"),
}


def contract_ids() -> list[str]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return [c["id"] for c in config["tool"]["importlinter"]["contracts"]]


def lint(root: Path, contract: str | None = None) -> int:
    """lint-imports' exit code on the tree at `root` (0: every contract checked is kept)."""
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert exe, "import-linter is a dev dependency"
    args = [exe, "--no-cache"] + (["--contract", contract] if contract else [])
    r = subprocess.run(args, cwd=root, capture_output=True, text=True,
                       env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})
    assert r.returncode in (0, 1), r.stdout + r.stderr  # 1: a contract broken; else: misuse
    return r.returncode


def test_import_contracts_are_kept():
    assert lint(ROOT) == 0
    for contract in contract_ids():
        assert lint(ROOT, contract) == 0, contract


def test_every_contract_has_a_case_that_breaks_it():
    assert sorted(contract_ids()) == sorted(BREAKERS)


@pytest.mark.parametrize("contract", sorted(BREAKERS))
def test_a_contract_reports_the_import_it_forbids(tmp_path, contract):
    """A copy of the tree keeps the contract; with the forbidden import added it breaks it."""
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    assert lint(tmp_path, contract) == 0
    module, source = BREAKERS[contract]
    (tmp_path / module).write_text(source)
    assert lint(tmp_path, contract) == 1
