"""The version a run records is the version the package declares."""

import tomllib
from pathlib import Path

import mapreplay
from mapreplay.training.plumbing import library_versions


def test_the_package_and_pyproject_name_one_version_and_runs_record_it():
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert pyproject["project"]["version"] == mapreplay.__version__ == "0.2.0"
    assert library_versions()["mapreplay"] == "0.2.0"
