"""The README's Python examples run as written (the README must stay true)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).parent.parent / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def _run(block, tmp_path):
    result = subprocess.run(
        [sys.executable, "-c", block], capture_output=True, text=True, cwd=tmp_path, timeout=600
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "nan" not in result.stdout.lower()
    return result.stdout.strip().splitlines()


def test_readme_has_the_two_examples():
    assert len(BLOCKS) == 2  # "In Python" and "Gradients"
    assert "jax.grad" in BLOCKS[1] and "jax.jacfwd" in BLOCKS[1]


def test_readme_python_example_runs(tmp_path):
    lines = _run(BLOCKS[0], tmp_path)
    assert len(lines) == 3


@pytest.mark.tier2
def test_readme_gradient_example_runs(tmp_path):
    """jax.grad and jax.jacfwd print the same derivative (measured 3e-12 apart), of a run
    that stays clear of the clamped contact."""
    first, second = _run(BLOCKS[1], tmp_path)
    (grad, below), jacfwd = (float(v) for v in first.split()), float(second)
    assert abs(grad - jacfwd) <= 1e-6 * abs(grad) and below == 0.0
