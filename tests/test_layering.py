"""The layering a real session relies on: what a command loads, checked in a fresh interpreter."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def loaded_modules(statement: str) -> list[str]:
    """Modules of the project loaded by ``statement`` in a new Python process."""
    code = f"{statement}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("command", ["run", "serve", "doctor", "pose", "record"])
def test_a_real_robots_command_loads_nothing_of_the_simulated_world(command: str) -> None:
    modules = loaded_modules(f"import controller.commands.{command}")
    assert f"controller.commands.{command}" in modules
    assert [m for m in modules if m == "sim" or m.startswith("sim.")] == []


def test_the_error_every_command_raises_imports_nothing_of_the_project() -> None:
    added = set(loaded_modules("import controller.errors")) - set(loaded_modules("pass"))
    assert added == {"controller", "controller.errors"}
