"""jaxshift's public API: every exported name is its module's object, importing the package is light,
and docs/api.md is what the code generates."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import jaxshift
from experiments import api_page


def test_every_exported_name_is_the_object_of_its_module() -> None:
    assert jaxshift.__all__ == sorted(jaxshift.exported())
    for name, (module, attribute) in jaxshift.exported().items():
        assert getattr(jaxshift, name) is getattr(importlib.import_module(f"jaxshift.{module}"), attribute), name
    assert set(jaxshift.__all__) <= set(dir(jaxshift))
    with pytest.raises(AttributeError, match="module 'jaxshift' has no attribute 'trian'"):
        jaxshift.trian  # noqa: B018


def test_importing_the_package_imports_neither_jax_nor_its_modules() -> None:
    code = "import sys, jaxshift; print(sorted(m for m in sys.modules if m == 'jax' or m.startswith('jaxshift.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_api_page_is_generated_from_the_code() -> None:
    assert api_page.main(["--check"]) == 0, "docs/api.md is stale: run python -m experiments.api_page"
    text = api_page.page()
    for name in jaxshift.__all__:
        assert f"| `{name}` |" in text
