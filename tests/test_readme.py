"""The README's examples run: the Python API block, and every command line whose inputs ship
with the repository (outputs go to a temporary folder)."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from dgeo_graph.cli import main as dgeo

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def blocks(kind: str) -> list:
    return re.findall(rf"```{kind}\n(.*?)```", README, re.S)


def commands() -> list:
    out = []
    for block in blocks("sh"):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = line.split("  #")[0].strip()
            if line.startswith("dgeo "):
                out.append(shlex.split(line)[1:])
    return out


def shipped(argv) -> bool:
    """All file arguments exist in the repository (or are outputs)."""
    outputs = {argv[i + 1] for i, a in enumerate(argv[:-1]) if a in ("-o", "--output")}
    files = [a for a in argv if re.search(r"\.(csv|toml|json|out|sbet)$", a) and a not in outputs]
    return bool(files) and all((ROOT / f).exists() for f in files)


RUNNABLE = [a for a in commands() if shipped(a)]


def test_the_readme_has_runnable_examples():
    assert len(RUNNABLE) >= 3, RUNNABLE


@pytest.mark.parametrize("argv", RUNNABLE, ids=[" ".join(a[:2]) for a in RUNNABLE])
def test_readme_command_runs(argv, tmp_path):
    args = []
    for i, a in enumerate(argv):
        if i and argv[i - 1] in ("-o", "--output"):
            args.append(str(tmp_path / Path(a).name))
        elif (ROOT / a).exists() and "/" in a:
            args.append(str(ROOT / a))
        else:
            args.append(a)
    assert dgeo(args) == 0


def test_the_python_api_example_runs(tmp_path):
    code = blocks("python")[0].replace('"datasets/', f'"{ROOT}/datasets/')
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "RESULT.json").exists()
