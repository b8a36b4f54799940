"""`jaxsd run E2 --strata N` -> experiments.e2.run(n=N); no solve (E2's run is replaced)."""

import inspect

import pytest


@pytest.fixture
def fake_e2_run(monkeypatch, tmp_path):
    """experiments.e2.run replaced by a recorder with the real one's signature (no solve)."""
    import experiments.e2 as e2

    calls = []

    def run(out, quick=False, *, model=None, n=None, b_values=e2.B_VALUES):
        calls.append({"out": out, "quick": quick, "n": n})
        return tmp_path / "summary.json"

    assert list(inspect.signature(run).parameters) == list(inspect.signature(e2.run).parameters)
    monkeypatch.setattr(e2, "run", run)
    return calls


@pytest.mark.parametrize("quick", [False, True])
def test_cli_strata_reaches_e2_run(fake_e2_run, tmp_path, quick):
    from jaxsd._cli import main

    argv = ["run", "E2", "--strata", "23", "--out", str(tmp_path), "--no-cache"]
    assert main(argv + (["--quick"] if quick else [])) == 0
    assert fake_e2_run == [{"out": tmp_path / "E2", "quick": quick, "n": 23}]


def test_cli_without_strata_uses_e2s_default(fake_e2_run, tmp_path):
    from jaxsd._cli import main

    assert main(["run", "E2", "--out", str(tmp_path), "--no-cache"]) == 0
    assert fake_e2_run == [{"out": tmp_path / "E2", "quick": False, "n": None}]


def test_cli_bad_strata_is_one_line_exit_2(fake_e2_run, tmp_path, capsys):
    from jaxsd._cli import main

    assert main(["run", "E2", "--strata", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["jaxsd run: E2 --strata must be >= 1; got 0"]
    assert fake_e2_run == [] and not (tmp_path / "E2").exists()


def test_cli_strata_for_another_experiment_is_refused(monkeypatch, tmp_path, capsys):
    import experiments.e0 as e0
    from jaxsd._cli import main

    def run(out, quick=False):
        raise AssertionError("E0 was run")

    monkeypatch.setattr(e0, "run", run)
    assert main(["run", "E0", "--strata", "4", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["jaxsd run: E0 has no --strata option (only E2 takes it)"]
