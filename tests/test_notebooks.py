"""Every notebook in notebooks/ runs top to bottom at smoke size (JAXSD_SMOKE=1).

The notebooks are stored with their outputs stripped; this runner executes their code cells
in order in one namespace, in a subprocess, as a kernel would (no Jupyter needed in CI).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))

RUNNER = """
import json, sys
import matplotlib
matplotlib.use("Agg")
cells = json.load(open(sys.argv[1]))["cells"]
namespace = {"__name__": "__main__"}
for i, cell in enumerate(cells):
    if cell["cell_type"] == "code":
        source = "".join(cell["source"])
        lines = [l for l in source.splitlines() if not l.lstrip().startswith(("%", "!"))]
        exec(compile("\\n".join(lines), f"{sys.argv[1]}[cell {i}]", "exec"), namespace)
print("NOTEBOOK-OK")
"""


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path):
    env = dict(os.environ, JAXSD_SMOKE="1", MPLBACKEND="Agg")
    result = subprocess.run(
        [sys.executable, "-c", RUNNER, str(path)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "NOTEBOOK-OK" in result.stdout


def test_notebooks_are_stored_without_outputs():
    for path in NOTEBOOKS:
        for cell in json.loads(path.read_text())["cells"]:
            if cell["cell_type"] == "code":
                assert not cell.get("outputs"), f"{path.name}: strip outputs before committing"


#: The notebooks of issue 8: a d-sweep, gradients and the dividing-streamline Newton, a tour
#: of the experiments at smoke size, and a bed of the user's own.
EXPECTED = {"d_sweep", "gradients", "tour", "your_own_bed"}


def test_the_issue_8_notebooks_are_there():
    assert EXPECTED <= {p.stem for p in NOTEBOOKS}


def test_notebooks_are_stored_for_readable_diffs():
    """nbformat 4 JSON with one-space indentation, one source line per list entry, stable
    cell ids and no execution counts: a change to a cell is a change to its lines only."""
    for path in NOTEBOOKS:
        text = path.read_text()
        notebook = json.loads(text)
        assert text.rstrip("\n") == json.dumps(notebook, indent=1, ensure_ascii=False), path.name
        assert notebook["nbformat"] == 4
        ids = [cell.get("id") for cell in notebook["cells"]]
        assert None not in ids and len(set(ids)) == len(ids), f"{path.name}: cell ids"
        for cell in notebook["cells"]:
            source = cell["source"]
            assert isinstance(source, list), f"{path.name}: source must be a list of lines"
            assert all(line.endswith("\n") for line in source[:-1]), path.name
            assert not source or "\n" not in source[-1], path.name
            if cell["cell_type"] == "code":
                assert cell.get("execution_count") is None, f"{path.name}: execution count"


def test_notebook_code_compiles():
    """Every code cell is valid Python (a quick check before the slow runs above)."""
    for path in NOTEBOOKS:
        for i, cell in enumerate(json.loads(path.read_text())["cells"]):
            if cell["cell_type"] == "code":
                lines = [line for line in "".join(cell["source"]).splitlines()
                         if not line.lstrip().startswith(("%", "!"))]  # fmt: skip
                compile("\n".join(lines), f"{path.name}[cell {i}]", "exec")
