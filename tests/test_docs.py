"""docs/api.md is generated from the docstrings (docs/gen_api.py) and must be up to date;
every public name has a docstring of its own; README links the reference."""

import importlib.util
import inspect
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def gen_api():
    spec = importlib.util.spec_from_file_location("gen_api", ROOT / "docs" / "gen_api.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_api_reference_is_up_to_date(gen_api):
    current = (ROOT / "docs" / "api.md").read_text()
    assert current == gen_api.render(), "docs/api.md is stale: run python docs/gen_api.py"


def test_every_public_name_has_a_docstring(gen_api):
    objects = gen_api.documented_objects()
    assert len(objects) > 40  # the top-level names plus jaxsd.scenes and jaxsd.plot
    missing = [name for name, obj in objects if not gen_api.own_docstring(obj)]
    assert not missing, f"public names without a docstring: {missing}"


def test_every_public_name_is_in_a_named_group(gen_api):
    text = gen_api.render()
    for name, _ in gen_api.documented_objects():
        assert f"### `{name}`" in text
    assert "## Other" not in text, "a public name is in no group: add it to gen_api.GROUPS"


def test_public_names_follow_the_package(gen_api):
    import jaxsd

    names = gen_api.public_names(jaxsd)
    assert "simulate" in names and "Scene" in names
    assert "scenes" not in names and "plot" not in names  # modules get their own sections
    assert all(not inspect.ismodule(getattr(jaxsd, n)) for n in names)


def test_signatures_are_stable(gen_api):
    """No memory addresses (reprs of default objects) in the rendered reference."""
    assert " at 0x" not in gen_api.render()


def test_own_docstring_rejects_the_dataclass_placeholder(gen_api):
    import dataclasses

    @dataclasses.dataclass
    class Bare:
        x: int

    @dataclasses.dataclass
    class Documented:
        """Has one."""

        x: int

    assert gen_api.own_docstring(Bare) is None
    assert gen_api.own_docstring(Documented) == "Has one."


def test_readme_links_the_api_reference():
    assert "docs/api.md" in (ROOT / "README.md").read_text()
