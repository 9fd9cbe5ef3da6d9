"""Every seam that takes a new implementation by name is one :class:`Registry` in
``config/registry.py``: a new export format or flight dynamics is one module plus one line
there, and the manifest's choices and the CLI's come from its names."""

from __future__ import annotations

import typing

from datafactory.config import registry
from datafactory.config.flights import FlightsSection
from datafactory.config.registry import DYNAMICS, FORMATS, Registry


def test_formats_and_dynamics_are_the_one_registry():
    from datafactory import export
    from datafactory.flights import dynamics

    assert isinstance(FORMATS, Registry) and isinstance(DYNAMICS, Registry)
    assert export.FORMATS is FORMATS
    assert dynamics.DYNAMICS is DYNAMICS
    for name in ("BACKENDS", "LABELLERS", "AUDITS", "POLICIES", "DYNAMICS", "FORMATS"):
        assert isinstance(getattr(registry, name), Registry), name


def test_every_format_builds_its_exporter():
    from datafactory.export import get_exporter

    for name in FORMATS:
        assert get_exporter(name).name == name


def test_the_dynamics_setting_takes_the_registrys_names():
    choices = typing.get_args(FlightsSection.model_fields["dynamics"].annotation)
    assert choices == DYNAMICS.names == ("kinematic", "pybullet")
    for name in DYNAMICS:
        fc = FlightsSection(dynamics=name)
        assert DYNAMICS[name].sweep_m(fc) >= 0.0


def test_the_export_folders_an_out_may_hold_are_the_formats():
    from datafactory.io.outdir import OWNED

    assert OWNED["export"] == FORMATS.names
