"""A study's environment: the science's packages, and the service's added by the service's drivers (the science
names none of them: issue 26's seam)."""

from __future__ import annotations

from importlib import metadata

from motionlearn.report.environment import PACKAGES, environment
from services.studies.driver import SERVICE_PACKAGES


def test_the_service_adds_its_packages_to_the_sciences():
    science = environment()
    assert list(science["packages"]) == list(PACKAGES) and "sqlalchemy" not in science["packages"]
    both = environment(packages=SERVICE_PACKAGES)
    assert list(both["packages"]) == [*PACKAGES, *SERVICE_PACKAGES]
    assert both["packages"]["sqlalchemy"] == metadata.version("sqlalchemy")
    assert environment(packages=("numpy",))["packages"] == science["packages"]  # listed once
